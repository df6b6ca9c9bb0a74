"""``promote``'s skip of the clusters a step cannot have changed (``Unchanged``, used when the
floors are frozen) gives the same map as judging every cluster at every step: replays of
random scenes with repeated ghosts, objects that vanish next to pending clusters (the
duplicate and the other-class guards then let them through) and positions refined as
sessions see the objects, run both ways and compared object for object and candidate for
candidate."""

from __future__ import annotations

import random

import numpy as np
import pytest

import hdmap.mapping.promote as promote_mod
from hdmap.geo.geodesy import geodetic_from_enu
from hdmap.mapping import MapObject, Observation, Params, SessionEvidence, replay
from hdmap.mapping.existence import Pass
from hdmap.mapping.types import MapDiff

ORIGIN = np.array([48.1374, 11.5755, 520.0])
CLASSES = ("post", "sign", "hydrant", "cone")


def llh(e: float, n: float) -> tuple[float, float, float]:
    lat, lon, h = geodetic_from_enu(np.array([e, n, 0.0]), ORIGIN)
    return float(lat), float(lon), float(h)


def scene(seed: int, rule: str) -> tuple[list[MapObject], list[SessionEvidence]]:
    """Surveyed objects in a 150 m square, some of which vanish at a random session, with a
    same-class ghost 3-5 m from some (a duplicate the guard holds while the object stands)
    and an other-class ghost on top of others; ghosts at fixed spots seen by some passes."""
    rng = random.Random(seed)
    survey = [MapObject(f"o{i}", rng.choice(CLASSES[:3]),
                        llh(rng.uniform(0, 150), rng.uniform(0, 150))) for i in range(40)]
    vanish = {o.object_id: rng.randrange(5, 40) for o in rng.sample(survey, 10)}
    spots: list[tuple[str, float, float, float]] = []  # class, east, north, how often seen
    for _ in range(12):  # ghosts anywhere
        spots.append((rng.choice(CLASSES), rng.uniform(0, 150), rng.uniform(0, 150),
                      rng.uniform(0.1, 0.5)))
    sessions = []
    pos = {o.object_id: o for o in survey}
    enu = {o.object_id: _enu_of(o) for o in survey}
    for oid in vanish:  # beside a vanishing object: a same-class and an other-class ghost
        e, n = enu[oid]
        a = rng.uniform(0, 2 * np.pi)
        spots.append((pos[oid].cls, e + 4 * np.cos(a), n + 4 * np.sin(a), 0.6))
        other = next(c for c in CLASSES if c != pos[oid].cls and c != "cone")
        spots.append((other, e + 0.2, n - 0.2, 0.5))
    for i in range(45):
        sid = f"s{i:02d}"
        t = 1_000 + i
        faced = {o.object_id for o in survey if rng.random() < 0.7}
        obs: list[Observation] = []
        k = 0
        for oid in sorted(faced):
            if i >= vanish.get(oid, 10**9) or rng.random() < 0.1:
                continue  # gone, or missed
            e, n = enu[oid]
            obs.append(_ob(sid, pos[oid].cls, e + rng.gauss(0, 0.4), n + rng.gauss(0, 0.4),
                           t, k))
            k += 1
        for cls, e, n, p in spots:
            if rng.random() < p:
                obs.append(_ob(sid, cls, e + rng.gauss(0, 0.5), n + rng.gauss(0, 0.5), t, k))
                k += 1
        if rule == "evidence":
            passes = {oid: Pass(range_m=(12.0,) * 6, off_axis_rad=(0.1,) * 6) for oid in faced}
            sessions.append(SessionEvidence(sid, t, tuple(obs), frozenset(faced),
                                            passes=passes))
        else:
            sessions.append(SessionEvidence(sid, t, tuple(obs), frozenset(faced)))
    return survey, sessions


def _enu_of(o: MapObject) -> tuple[float, float]:
    from hdmap.geo.geodesy import enu_from_geodetic

    v = enu_from_geodetic(np.array(o.llh), ORIGIN)
    return float(v[0]), float(v[1])


def _ob(sid: str, cls: str, e: float, n: float, t: int, k: int) -> Observation:
    return Observation(obs_id=f"{sid}:{k}", session_id=sid, device_id="d-" + sid, t_ns=t,
                       cls=cls, llh=llh(e, n), cov_enu_m2=((0.25, 0, 0), (0, 0.25, 0),
                                                           (0, 0, 0.25)),
                       n_frames=8, mean_confidence=0.8)


def _summary(d: MapDiff) -> tuple[list[tuple[object, ...]], list[str]]:
    objs: list[tuple[object, ...]] = [
        (o.object_id, o.cls, o.status, o.llh, o.support, o.misses, sorted(o.seen_by),
         sorted(o.missed_by), o.existence_llr) for o in d.objects]
    return objs, sorted(c.observation.obs_id for c in d.candidates)


@pytest.mark.parametrize("rule", ["visible", "evidence"])
@pytest.mark.parametrize("seed", range(6))
def test_skipping_unchanged_clusters_gives_the_map_of_judging_all(
        seed: int, rule: str, monkeypatch: pytest.MonkeyPatch) -> None:
    survey, sessions = scene(seed, rule)
    params = Params(delete_rule=rule, frozen_floors={"post": 0.1}, refine_added=True)  # type: ignore[arg-type]
    skipped = replay(survey, sessions, params)
    calls: list[bool] = []
    real = promote_mod._unchanged

    def never(*a: object, **k: object) -> bool:
        calls.append(real(*a, **k))  # type: ignore[arg-type]
        return False

    monkeypatch.setattr(promote_mod, "_unchanged", never)
    judged = replay(survey, sessions, params)
    assert _summary(skipped) == _summary(judged)
    assert any(calls), "the scene never let a cluster be skipped: the test tests nothing"
    adds = [o for o in judged.objects if o.object_id.startswith("add:")]
    assert adds, "no cluster was ever promoted"
    deleted = [o for o in judged.objects if o.status == "deleted"]
    assert deleted, "no object vanished from the map"
