"""A small scene with known truth for the store tests: 40 surveyed posts along a street,
two of them gone, a new cone; eight sessions drive it (views given as visible ids)."""

from __future__ import annotations

import numpy as np

from hdmap.geo.geodesy import geodetic_from_enu
from hdmap.mapping.types import MapObject, Observation, SessionEvidence
from hdmap.ports import Region

ORIGIN = np.array([51.0466, -114.0719, 1048.0])
REMOVED = {"post-03", "post-17"}


def llh(e: float, n: float) -> tuple[float, float, float]:
    p = geodetic_from_enu(np.array([e, n, 1.0]), ORIGIN)
    return float(p[0]), float(p[1]), float(p[2])


def survey() -> list[MapObject]:
    return [MapObject(f"post-{i:02d}", "post", llh(10.0 * i, 8.0 if i % 2 else -8.0))
            for i in range(40)]


def region() -> Region:
    lo, hi = llh(-100, -100), llh(500, 100)
    return Region(lo[0], lo[1], hi[0], hi[1])


def sessions(n: int = 8, seed: int = 0) -> list[SessionEvidence]:
    rng = np.random.default_rng(seed)
    posts = survey()
    out = []
    for s in range(n):
        sid = f"00000000-0000-4000-8000-{s:012d}"
        obs = []
        for i, p in enumerate(posts):
            if p.object_id in REMOVED:
                continue
            e, nn = 10.0 * i, (8.0 if i % 2 else -8.0)
            obs.append(Observation(f"{sid}:post:{i}", sid, f"dev{s % 3}", 1000 + s, "post",
                                   llh(e + rng.normal(0, 0.4), nn + rng.normal(0, 0.4)),
                                   n_frames=5))
        if s < 5:
            obs.append(Observation(f"{sid}:cone:0", sid, f"dev{s % 3}", 1000 + s, "cone",
                                   llh(155 + rng.normal(0, 0.3), 4 + rng.normal(0, 0.3)),
                                   n_frames=4))
        out.append(SessionEvidence(sid, 1_000_000 * (s + 1), tuple(obs),
                                   frozenset(p.object_id for p in posts)))
    return out
