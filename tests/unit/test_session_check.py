"""The session check (hdmap.mapping.session_check) on constructed sessions, and a replay in
which blind and half-blind sessions would delete objects that are there."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from hdmap.geo.geodesy import geodetic_from_enu
from hdmap.mapping.derive import replay
from hdmap.mapping.existence import DetectionModel, Pass
from hdmap.mapping.session_check import (
    BLIND,
    CLASS_BLIND,
    OFFSET,
    CheckParams,
    Faced,
    check_session,
)
from hdmap.mapping.types import DEFAULT_MATCH_M, MapObject, Observation, Params, SessionEvidence

ORIGIN = np.array([51.045, -114.065, 1045.0])
MODEL = DetectionModel()
CLOSE = Pass(range_m=tuple(float(r) for r in np.linspace(20, 8, 12)),
             off_axis_rad=(0.1,) * 12)  # daylight, 12 keyframes at 20-8 m: p about 0.95
# 12 keyframes at 28-16 m at night (headlights: the night range is 55 % of the day's)
NIGHT = Pass(range_m=tuple(float(r) for r in np.linspace(28, 16, 12)),
             off_axis_rad=(0.1,) * 12, light="night")


def _llh(east_m: float, north_m: float = 0.0) -> tuple[float, float, float]:
    lat, lon, h = geodetic_from_enu(np.array([east_m, north_m, 0.0]), ORIGIN)
    return float(lat), float(lon), float(h)


def _survey(n: int, cls: str = "hydrant", north_m: float = 0.0) -> list[MapObject]:
    return [MapObject(f"{cls}-{i:02d}", cls, _llh(20.0 * i, north_m)) for i in range(n)]


def _obs(sid: str, objects: list[MapObject], off_east_m: float = 0.3) -> list[Observation]:
    out = []
    for i, o in enumerate(objects):
        east = 20.0 * int(o.object_id.rsplit("-", 1)[1]) + off_east_m
        north = 0.0 if o.cls == "hydrant" else 5.0
        out.append(Observation(f"{sid}:{i}", sid, "dev", 1_000 + i, o.cls, _llh(east, north),
                               n_frames=8))
    return out


def _check(faced: list[Faced], obs: list[Observation] | None = None,
           survey: list[MapObject] | None = None, model: DetectionModel = MODEL):
    return check_session("s", faced, obs or [], survey or [], model, DEFAULT_MATCH_M,
                         CheckParams())


def _faced(n: int, hits: int, p: Pass = CLOSE, cls: str = "hydrant") -> list[Faced]:
    return [Faced(cls, p, i < hits) for i in range(n)]


def test_a_normal_session_passes() -> None:
    c = _check(_faced(30, 28))
    assert c.code is None and not c.quarantined
    assert c.overall.faced == 30 and c.overall.hits == 28
    assert 26 < c.overall.expected < 30 and c.overall.ratio is not None and c.overall.ratio > 0.9


def test_a_blind_session_is_quarantined() -> None:
    c = _check(_faced(30, 0))
    assert c.code == BLIND and c.quarantined
    assert "0 of the 30" in c.message
    assert c.to_dict()["code"] == BLIND


def test_a_half_blind_session_is_quarantined() -> None:
    assert _check(_faced(30, 6)).code == BLIND  # a fifth of what the fleet sees


def test_a_slightly_worse_session_is_not() -> None:
    assert _check(_faced(30, 22)).code is None  # 0.77 of the fleet's rate: a bad day


def test_too_few_passes_are_not_judged() -> None:
    assert _check(_faced(4, 0)).code is None  # expected under 5 hits: nothing to go on


def test_a_normal_night_session_passes_and_a_dark_one_does_not() -> None:
    p_night = MODEL.p_pass("hydrant", NIGHT)
    assert 0.2 < p_night < 0.9  # the night model expects fewer hits than the day one
    n = 40
    normal = round(n * p_night)
    assert _check(_faced(n, normal, NIGHT)).code is None
    assert _check(_faced(n, normal - 2, NIGHT)).code is None
    dark = _check(_faced(n, 0, NIGHT))  # night without lights
    assert dark.code == BLIND
    # judged by the daylight rate, the same night session would look like a failing camera
    day = replace(NIGHT, light="day")
    assert normal < 0.5 * n * MODEL.p_pass("hydrant", day)
    assert _check(_faced(n, normal, day)).code == BLIND


def test_one_class_failing_is_flagged() -> None:
    faced = _faced(30, 29) + _faced(20, 0, cls="post")
    c = _check(faced)
    assert c.code == CLASS_BLIND and "post 0 of 20" in c.message
    assert c.by_class["hydrant"].hits == 29


def test_a_shifted_session_is_quarantined_for_its_offset() -> None:
    survey = _survey(20)
    good = _check(_faced(20, 19), _obs("s", survey, 0.4), survey)
    assert good.code is None and good.offset_m is not None and good.offset_m < 0.5
    # 15 m off: after the correction its observations land between the surveyed objects
    # (every 20 m): the nearest lies about 5 m away, beyond the matching distance of 3 m
    shifted = _check(_faced(20, 19), _obs("s", survey, 15.0), survey)
    assert shifted.code == OFFSET and shifted.offset_m is not None and shifted.offset_m > 3.0
    assert "beyond the matching distance 3 m" in shifted.message


def test_the_check_can_be_turned_off() -> None:
    c = check_session("s", _faced(30, 0), [], [], MODEL, DEFAULT_MATCH_M,
                      CheckParams(enabled=False))
    assert c.code is None and c.overall.hits == 0


def _evidence(sid: str, t_ns: int, survey: list[MapObject], present: list[MapObject],
              keep: float = 1.0) -> SessionEvidence:
    rng = np.random.default_rng(sum(sid.encode()))
    seen = [o for o in present if rng.random() < keep]
    return SessionEvidence(sid, t_ns, tuple(_obs(sid, seen)),
                           passes={o.object_id: CLOSE for o in survey})


def test_replay_blind_sessions_delete_nothing_that_is_there() -> None:
    survey = _survey(30)
    removed = survey[7]
    present = [o for o in survey if o is not removed]
    # two good sessions, three blind ones and one that keeps a fifth of its detections:
    # the bad ones outnumber the good, so their misses outweigh the good ones' sightings
    evidence = [_evidence(f"good-{i}", 100 * i, survey, present) for i in range(2)]
    bad = {"blind-a", "blind-b", "blind-c", "half-d"}
    evidence += [_evidence(sid, 50 + 100 * i, survey, present,
                           keep=0.2 if sid.startswith("half") else 0.0)
                 for i, sid in enumerate(sorted(bad))]
    no_check = replace(Params(), session_check=CheckParams(enabled=False))
    no_fit = replace(Params(), existence=replace(Params().existence, fit_min_trials=0))
    # unchecked, the pooled fit takes the fleet for a poor one and finds no removal; with
    # the fit off, the blind sessions' misses delete objects that are there
    assert replay(survey, evidence, no_check).deletes == []
    unfit = replay(survey, evidence, replace(no_fit, session_check=CheckParams(enabled=False)))
    assert len(set(unfit.deletes) - {removed.object_id}) > 10
    for params in (Params(), no_fit):
        on = replay(survey, evidence, params)
        assert on.deletes == [removed.object_id]
        assert {s for s, c in on.checks.items() if c.quarantined} == bad
        assert all(on.checks[f"good-{i}"].code is None for i in range(2))
        gone = next(o for o in on.objects if o.object_id == removed.object_id)
        assert not gone.missed_by & bad and len(gone.missed_by) == 2
