"""Degraded sessions mixed into the accuracy benchmark (``hdmap bench accuracy --degraded``).

A fleet has bad phones: a covered or blind camera (no detections at all), a detector that
fails on that phone or a night without lights (a fifth of its detections kept), a position
fix shifted by a constant offset (every keyframe position and every observation moved
15 m east, the map-aided correction left to cope), or, for comparison, no session at all
(``absent``: the drive is left out, what the good sessions alone can find). :data:`DEGRADED`
names the mixes the benchmark runs; the sessions degraded are spread over the drives in
recording order (:func:`degraded_sessions`).
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from hdmap.bundle.model import Session
from hdmap.bundle.validate import read_session
from hdmap.geo.geodesy import enu_from_geodetic, geodetic_from_enu
from hdmap.pipeline.run import (
    PerceivedSession,
    PipelineOptions,
    SessionResult,
    map_perceived,
    perceive_session,
    process_bundle,
)
from hdmap.ports import Detections, FramePoses, MapStore, Perception

Kind = Literal["blind", "half-blind", "shifted", "absent"]
HALF_BLIND_KEEP = 0.2  # share of a half-blind session's detections kept
SHIFT_EN_M = (15.0, 0.0)  # a shifted session's constant position error (east, north m)

# name -> (how many of the sessions, what is wrong with them)
DEGRADED: dict[str, tuple[int, Kind]] = {
    "blind-1": (1, "blind"), "blind-2": (2, "blind"), "blind-3": (3, "blind"),
    "blind-5": (5, "blind"), "half-blind-1": (1, "half-blind"),
    "half-blind-2": (2, "half-blind"), "shifted-1": (1, "shifted"),
    # the same drives left out: the ceiling a perfect session check could reach
    "absent-1": (1, "absent"), "absent-2": (2, "absent"), "absent-3": (3, "absent"),
    "absent-5": (5, "absent"),
}


def degraded_sessions(name: str, ordered_ids: Sequence[str]) -> dict[str, Kind]:
    """Which sessions ``name`` degrades (``"none"``: none): ``n`` of them spread evenly
    over ``ordered_ids`` (recording order), the second of them first, so that the first
    session of the drives stays a good one."""
    if name == "none":
        return {}
    if name not in DEGRADED:
        raise ValueError(f"unknown degraded mix {name!r}: none or one of {', '.join(DEGRADED)}")
    n, kind = DEGRADED[name]
    total = len(ordered_ids)
    picks = sorted({min(total - 1, 1 + (i * total) // max(n, 1)) for i in range(n)})
    return {ordered_ids[i]: kind for i in picks}


@dataclasses.dataclass(slots=True)
class DegradedPerception:
    """``inner``'s detections, with every detection of a ``blind`` session dropped and all
    but :data:`HALF_BLIND_KEEP` of a ``half-blind`` one's (a fixed draw per session)."""

    inner: Perception
    kinds: Mapping[str, Kind]
    name: str = "degraded"

    def detect(self, session: Session, frames: NDArray[np.int64], *,
               poses: FramePoses | None = None,
               progress: Callable[[int, int], None] | None = None) -> Detections:
        det = self.inner.detect(session, frames, poses=poses, progress=progress)
        kind = self.kinds.get(session.session_id)
        if kind == "blind":
            return det.select(np.zeros(len(det), bool))
        if kind == "half-blind":
            seed = int.from_bytes(hashlib.sha256(session.session_id.encode()).digest()[:8],
                                  "little")
            keep = np.random.default_rng(seed).random(len(det)) < HALF_BLIND_KEEP
            return det.select(keep)
        return det


def shifted(p: PerceivedSession, shift_en_m: tuple[float, float] = SHIFT_EN_M
            ) -> PerceivedSession:
    """``p`` with its keyframe positions and observations moved by ``shift_en_m`` (a GNSS
    fix off by a constant: what a phone with a bad position source reports)."""
    if not len(p.key_t_ns):
        return p
    origin = p.key_position_llh[0].copy()
    d = np.array([shift_en_m[0], shift_en_m[1], 0.0])

    def move(llh: NDArray[np.float64]) -> NDArray[np.float64]:
        return geodetic_from_enu(enu_from_geodetic(llh, origin) + d, origin)

    obs = []
    for o in p.observations:
        lat, lon, h = move(np.array([o.llh]))[0]
        obs.append(dataclasses.replace(o, llh=(float(lat), float(lon), float(h))))
    return dataclasses.replace(p, key_position_llh=move(p.key_position_llh), observations=obs)


def process_degraded(bundle: str | Path, perception: Perception, store: MapStore,
                     options: PipelineOptions, kind: Kind | None) -> SessionResult:
    """:func:`hdmap.pipeline.process_bundle`, with a ``shifted`` session's perceived
    positions moved before the map stage (the other kinds are the perception's doing)."""
    if kind != "shifted":
        return process_bundle(bundle, perception, store, options)
    session = read_session(bundle, options.read)
    return map_perceived(shifted(perceive_session(session, perception, options)), store,
                         options)
