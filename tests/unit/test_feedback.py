"""Reviewers' rejections fed back to the engine (hdmap.mapping.feedback), by replay: a
rejected delete is not proposed again by the same evidence, new misses can still delete it
(with a higher bar); a rejected add stays pending until new sessions see it."""

from __future__ import annotations

import numpy as np

from hdmap.geo.geodesy import geodetic_from_enu
from hdmap.mapping.derive import replay
from hdmap.mapping.existence import Pass
from hdmap.mapping.feedback import Feedback, Rejection
from hdmap.mapping.types import MapObject, Observation, Params, SessionEvidence

ORIGIN = np.array([51.045, -114.065, 1045.0])
CLOSE = Pass(range_m=tuple(float(r) for r in np.linspace(20, 8, 12)),
             off_axis_rad=(0.1,) * 12)
PARAMS = Params()
HIDDEN = "hydrant-03"  # there, but every session so far missed it (a parked truck)
CONE_AT = (105.0, 4.0)  # east, north m: where some sessions see a "cone"


def _llh(east_m: float, north_m: float = 0.0) -> tuple[float, float, float]:
    lat, lon, h = geodetic_from_enu(np.array([east_m, north_m, 0.0]), ORIGIN)
    return float(lat), float(lon), float(h)


SURVEY = [MapObject(f"hydrant-{i:02d}", "hydrant", _llh(20.0 * i)) for i in range(10)]


def _session(sid: str, t_ns: int, miss: set[str], cone: bool = False) -> SessionEvidence:
    obs = [Observation(f"{sid}:{o.object_id}", sid, "dev", t_ns + i, "hydrant",
                       _llh(20.0 * i + 0.2), n_frames=8)
           for i, o in enumerate(SURVEY) if o.object_id not in miss]
    if cone:
        obs.append(Observation(f"{sid}:cone", sid, "dev", t_ns + 99, "cone", _llh(*CONE_AT),
                               n_frames=8))
    return SessionEvidence(sid, t_ns, tuple(obs), passes={o.object_id: CLOSE for o in SURVEY})


def _status(objects: list[MapObject], oid: str) -> str:
    return next(o.status for o in objects if o.object_id == oid)


def test_a_rejected_delete_is_not_proposed_again_by_the_same_misses() -> None:
    evidence = [_session(f"s{i}", 100 * i, {HIDDEN}) for i in range(2)]
    before = replay(SURVEY, evidence, PARAMS)
    assert before.deletes == [HIDDEN]  # two close daylight misses
    gone = next(o for o in before.objects if o.object_id == HIDDEN)
    feedback = Feedback.of([Rejection(HIDDEN, "delete", "hydrant", gone.llh, gone.missed_by)])
    after = replay(SURVEY, evidence, PARAMS, feedback)
    assert after.deletes == [] and _status(after.objects, HIDDEN) == "active"
    # new misses still count, with a higher bar: two more do not delete it (they would
    # have without the rejection), three do
    two = evidence + [_session(f"n{i}", 1000 + 100 * i, {HIDDEN}) for i in range(2)]
    assert replay(SURVEY, two, PARAMS, feedback).deletes == []
    three = [*two, _session("n2", 1300, {HIDDEN})]
    assert replay(SURVEY, three, PARAMS, feedback).deletes == [HIDDEN]


def test_a_rejected_add_stays_pending_until_new_sessions_see_it() -> None:
    evidence = [_session(f"s{i}", 100 * i, set(), cone=True) for i in range(3)]
    made = replay(SURVEY, evidence, PARAMS)
    (cone,) = made.adds
    feedback = Feedback.of([Rejection(cone.object_id, "add", "cone", cone.llh, cone.seen_by)])
    after = replay(SURVEY, evidence, PARAMS, feedback)
    assert after.adds == [] and {c.observation.cls for c in after.candidates} == {"cone"}
    # one more session that sees it is not enough: it takes as many new sessions as an add
    one = [*evidence, _session("n0", 1000, set(), cone=True)]
    assert replay(SURVEY, one, PARAMS, feedback).adds == []
    new = one + [_session(f"n{i}", 1000 + 100 * i, set(), cone=True) for i in (1, 2)]
    (again,) = replay(SURVEY, new, PARAMS, feedback).adds
    assert again.cls == "cone"
    # a rejection elsewhere, or of another class, suppresses nothing
    other = Feedback.of([Rejection("x", "add", "post", cone.llh, cone.seen_by),
                         Rejection("y", "add", "cone", _llh(160.0, 4.0), cone.seen_by)])
    assert len(replay(SURVEY, evidence, PARAMS, other).adds) == 1
