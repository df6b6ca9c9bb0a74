"""The existence estimate (``delete_rule="evidence"``): misses weighed by how likely the
session was to see the object, detections raising the belief again, order never mattering."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
from scipy.stats import binom

from hdmap.geo.geodesy import geodetic_from_enu
from hdmap.geo.visibility import Occluders, frames_seeing
from hdmap.mapping import MapObject, Observation, Params, SessionEvidence, replay
from hdmap.mapping.detection_fit import Trial, _at_least, fit_detection_model
from hdmap.mapping.existence import (
    DetectionModel,
    ExistenceParams,
    Pass,
    at_least,
    hit_llr,
    light_from_manifest,
    miss_llr,
)
from hdmap.mapping.session_check import CheckParams
from hdmap.mapping.types import ViewTrack
from hdmap.mapping.visible import visible_ids, visible_passes

ORIGIN = np.array([51.0466, -114.0719, 1048.0])
EVIDENCE = Params(delete_rule="evidence")


def llh(e: float, n: float, u: float = 0.0) -> tuple[float, float, float]:
    lat, lon, h = geodetic_from_enu(np.array([e, n, u]), ORIGIN)
    return float(lat), float(lon), float(h)


HYDRANT = MapObject("hydrant-1", "hydrant", llh(3.0, 8.0))
POLE = MapObject("pole-1", "traffic_light_pole", llh(4.0, 45.0))


def close_day(n: int = 12) -> Pass:
    """A drive-by in daylight: in view in n keyframes from 12 m down to 8 m, near the centre."""
    return Pass(tuple(np.linspace(12.0, 8.0, n)), tuple(np.linspace(0.1, 0.35, n)), 0.6, "day")


def far_night(n: int = 20) -> Pass:
    """In view for n keyframes at 43-47 m, at night."""
    return Pass(tuple(np.linspace(47.0, 43.0, n)), (0.1,) * n, 0.6, "night")


def miss(session: str, t: int, oid: str, p: Pass) -> SessionEvidence:
    return SessionEvidence(session, t, (), frozenset({oid}), passes={oid: p})


def hit(session: str, t: int, o: MapObject, p: Pass) -> SessionEvidence:
    obs = Observation(f"{session}:{o.cls}:0", session, "d", t, o.cls, o.llh, n_frames=8)
    return SessionEvidence(session, t, (obs,), frozenset({o.object_id}),
                           passes={o.object_id: p})


def status(diff_objects: list[MapObject], oid: str) -> str:
    return next(o.status for o in diff_objects if o.object_id == oid)


def test_hydrant_missed_from_close_in_daylight_by_two_sessions_goes() -> None:
    one = replay([HYDRANT], [miss("s1", 1, "hydrant-1", close_day())], EVIDENCE)
    assert one.deletes == []  # a bus in the way happens once
    two = replay([HYDRANT], [miss("s1", 1, "hydrant-1", close_day()),
                             miss("s2", 2, "hydrant-1", close_day())], EVIDENCE)
    assert two.deletes == ["hydrant-1"]
    # the same two sessions counted as misses by the count rule are not enough there
    assert replay([HYDRANT], [miss("s1", 1, "hydrant-1", close_day()),
                              miss("s2", 2, "hydrant-1", close_day())],
                  Params(delete_rule="visible")).deletes == []


def test_thin_pole_missed_at_long_range_at_night_by_six_stays() -> None:
    sessions = [miss(f"s{i}", i, "pole-1", far_night()) for i in range(6)]
    d = replay([POLE], sessions, EVIDENCE)
    assert d.deletes == []
    obj = d.objects[0]
    assert obj.misses == 6 and len(obj.missed_by) == 6  # they were counted, and weighed little
    assert EVIDENCE.existence.prior_logodds + obj.existence_llr > 1.5
    # the same six misses in daylight from close by delete it
    close = [miss(f"s{i}", i, "pole-1", close_day()) for i in range(6)]
    assert replay([POLE], close, EVIDENCE).deletes == ["pole-1"]


def test_detections_after_misses_bring_it_back() -> None:
    misses = [miss("s1", 1, "hydrant-1", close_day()), miss("s2", 2, "hydrant-1", close_day())]
    gone = replay([HYDRANT], misses, EVIDENCE)
    assert status(gone.objects, "hydrant-1") == "deleted"
    back = replay([HYDRANT], [*misses, hit("s3", 3, HYDRANT, close_day())], EVIDENCE)
    assert status(back.objects, "hydrant-1") == "active" and back.deletes == []
    assert back.keeps == ["hydrant-1"]  # matched although it had been deleted
    assert not back.adds and not back.candidates  # the sighting did not become a new object


def test_order_of_sessions_does_not_change_the_result() -> None:
    """Every assignment of recording times to two hits, three close misses and two far night
    misses gives the same beliefs and the same statuses."""
    kinds = [("h", close_day()), ("h", close_day(6)), ("m", close_day()), ("m", close_day(8)),
             ("m", close_day(5)), ("m", far_night()), ("m", far_night(30))]
    results = set()
    for perm in itertools.permutations(range(len(kinds)), len(kinds)):
        if perm[0] > 2:  # 5040 orders; a third of them is plenty and keeps the test quick
            continue
        evid = []
        for t, k in zip(perm, range(len(kinds)), strict=True):
            kind, p = kinds[k]
            sid = f"s{k}"
            evid.append(hit(sid, t, HYDRANT, p) if kind == "h" else miss(sid, t, "hydrant-1", p))
        d = replay([HYDRANT], evid, EVIDENCE)
        o = d.objects[0]
        results.add((o.status, round(o.existence_llr, 9), o.support, o.missed_by))
    assert len(results) == 1
    only = results.pop()
    assert only[0] == "active"
    # and the belief is the plain sum of the terms
    ep = EVIDENCE.existence
    total = sum(hit_llr("hydrant", p, ep) if kind == "h" else miss_llr("hydrant", p, ep)
                for kind, p in kinds)
    assert math.isclose(only[1], round(total, 9), abs_tol=1e-8)


def test_count_rules_leave_the_belief_alone() -> None:
    evid = [miss("s1", 1, "hydrant-1", close_day()), hit("s2", 2, HYDRANT, close_day())]
    for rule in ("visible", "region"):
        d = replay([HYDRANT], evid, Params(delete_rule=rule))  # type: ignore[arg-type]
        assert d.objects[0].existence_llr == 0.0


def test_detection_model_weighs_range_angle_and_light() -> None:
    m = DetectionModel()
    assert m.q("hydrant", 8.0, 0.0, 0.6, "day") > 0.85
    assert m.q("hydrant", 8.0, 0.0, 0.6, "night") < m.q("hydrant", 8.0, 0.0, 0.6, "day")
    assert m.q("hydrant", 8.0, 0.6, 0.6, "day") < m.q("hydrant", 8.0, 0.0, 0.6, "day")
    assert m.q("traffic_light_pole", 45.0, 0.0, 0.6, "night") < 0.05
    assert m.q("hydrant", 8.0, 0.0, 0.6, "unknown") == m.q("hydrant", 8.0, 0.0, 0.6, "day")
    ep = ExistenceParams()
    assert miss_llr("hydrant", close_day(), ep) < -2.5
    assert miss_llr("traffic_light_pole", far_night(), ep) > -0.1
    assert miss_llr("traffic_light_pole", far_night(), ep) <= 0.0


def test_at_least_is_the_binomial_tail() -> None:
    for n, q, m in ((10, 0.3, 3), (30, 0.05, 3), (5, 0.9, 5), (4, 0.5, 1)):
        assert math.isclose(at_least([q] * n, m), float(binom.sf(m - 1, n, q)), rel_tol=1e-9)
    assert at_least([0.2, 0.9], 3) == 0.0 and at_least([], 0) == 1.0


def test_light_from_manifest() -> None:
    assert light_from_manifest({"conditions": {"light": "night"}}) == "night"
    assert light_from_manifest({"look": {"condition": "dusk"}}) == "dusk"
    assert light_from_manifest({"conditions": {"light": "moonlit"}}) == "day"
    assert light_from_manifest({}) == "day"


def _views(light: str) -> ViewTrack:
    """A camera 1.5 m up driving north along x = 0 from n = 0 to 20 m, looking north, level:
    ``ned_from_camera`` maps camera x (right) to east, y (down) to down, z (forward) to north."""
    n = np.arange(0.0, 20.0, 1.0)
    pos = np.array([llh(0.0, float(v), 1.5) for v in n])
    R = np.repeat(np.array([[[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]]), len(n), 0)
    K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 180.0], [0.0, 0.0, 1.0]])
    return ViewTrack(pos, R, K, 640, 360, np.zeros(0, np.int64), np.zeros((0, 4)),
                     np.zeros(0), 40.0, light)


def test_visible_passes_carry_range_and_angle_and_agree_with_visible_ids() -> None:
    objs = [MapObject("h", "hydrant", llh(3.0, 30.0)), MapObject("far", "post", llh(3.0, 90.0)),
            MapObject("behind", "post", llh(0.5, -10.0)),
            MapObject("wide", "hydrant", llh(25.0, 12.0)),
            MapObject("gone", "hydrant", llh(-3.0, 25.0), status="deleted")]
    views = _views("night")
    p = visible_passes(objs, views, EVIDENCE)
    assert set(p) == {"h", "gone"}
    assert set(visible_passes(objs, views, EVIDENCE, statuses=("active",))) == visible_ids(
        objs, views, EVIDENCE)
    # independent: the camera at north n sees the hydrant at depth 30 - n, off axis by
    # atan(hypot(3, 1.5) / (30 - n)) (it stands on the ground 1.5 m below the camera)
    n = np.arange(0.0, 20.0, 1.0)
    np.testing.assert_allclose(p["h"].range_m, 30.0 - n, atol=1e-3)
    np.testing.assert_allclose(p["h"].off_axis_rad, np.arctan2(np.hypot(3.0, 1.5), 30.0 - n),
                               atol=1e-4)
    assert p["h"].light == "night"
    assert math.isclose(p["h"].half_fov_rad, math.atan2(320.0, 500.0))


def test_a_twin_seen_by_the_session_makes_its_miss_say_nothing() -> None:
    """Two hydrants 0.6 m apart are one cluster to a session, matched to one of them: the
    other's miss is no evidence (it would be deleted after two sessions otherwise)."""
    a = MapObject("a", "hydrant", llh(3.0, 8.0))
    b = MapObject("b", "hydrant", llh(3.6, 8.0))
    evid = [SessionEvidence(f"s{i}", i, (Observation(f"s{i}:h:0", f"s{i}", "d", i, "hydrant",
                                                     llh(3.1, 8.0), n_frames=8),),
                            frozenset({"a", "b"}), passes={"a": close_day(), "b": close_day()})
            for i in range(6)]
    d = replay([a, b], evid, EVIDENCE)
    assert d.deletes == [] and {o.object_id: o.support for o in d.objects} == {"a": 6, "b": 0}
    # 3 m apart they are told apart: the unseen one goes
    far_b = MapObject("b", "hydrant", llh(6.0, 8.0))
    assert replay([a, far_b], evid, EVIDENCE).deletes == ["b"]


def _trials_from(model: DetectionModel, n: int, seed: int) -> list[Trial]:
    """Passes of posts at 5-60 m by day and by night, observed as ``model`` says they would."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        light = "night" if i % 2 else "day"
        near = float(rng.uniform(5.0, 55.0))
        k = int(rng.integers(5, 30))
        p = Pass(tuple(np.linspace(near + 6.0, near, k)), tuple(rng.uniform(0, 0.5, k)), 0.6,
                 light)
        out.append(Trial("post", p, bool(rng.random() < model.p_pass("post", p))))
    return out


def test_fit_recovers_the_detection_rates_from_the_passes() -> None:
    truth = DetectionModel(q_frame={"day": 0.9, "dusk": 0.8, "night": 0.4},
                           range_scale={"day": 1.0, "dusk": 0.8, "night": 0.7},
                           pass_max={"post": 0.85})
    fitted = fit_detection_model(_trials_from(truth, 3000, seed=5), DetectionModel())
    assert fitted.q_frame["night"] in (0.3, 0.4, 0.5)  # the default says 0.6
    assert fitted.range_scale["night"] in (0.55, 0.7, 0.85)  # the default says 0.55
    assert fitted.q_frame["day"] in (0.8, 0.9, 0.95) and fitted.range_scale["day"] in (
        0.85, 1.0, 1.15)
    assert fitted.pass_max["post"] in (0.8, 0.85, 0.9)
    assert fitted.q_frame["dusk"] == 0.8  # no dusk passes: the default stays
    assert fitted.pass_max["hydrant"] == 0.95


def test_batched_tail_equals_the_scalar_one() -> None:
    rng = np.random.default_rng(1)
    q = rng.uniform(0, 1, (7, 9))
    q[2, 4:] = 0.0
    for m in (0, 1, 3, 5):
        assert np.allclose(_at_least(q, m), [at_least(list(row), m) for row in q])


def _street(n_sessions: int, light: str, missed: MapObject, n_missing: int,
            miss_pass: Pass) -> tuple[list[MapObject], list[SessionEvidence]]:
    """50 hydrants along a street that every session observes from 20-30 m in ``light``, and
    ``missed``, which the first ``n_missing`` sessions face (``miss_pass``) and do not see."""
    hydrants = [MapObject(f"hydrant-{i}", "hydrant", llh(10.0 * i, 30.0)) for i in range(50)]
    sessions = []
    for s in range(n_sessions):
        p = Pass(tuple(np.linspace(30.0, 20.0, 15)), (0.2,) * 15, 0.6, light)
        obs = tuple(Observation(f"s{s}:hydrant:{i}", f"s{s}", "d", s, "hydrant", o.llh,
                                n_frames=8) for i, o in enumerate(hydrants))
        passes = {o.object_id: p for o in hydrants} | (
            {missed.object_id: miss_pass} if s < n_missing else {})
        sessions.append(SessionEvidence(f"s{s}", s, obs, frozenset(passes), passes=passes))
    return [*hydrants, missed], sessions


def test_misses_at_night_count_once_the_sessions_show_night_is_no_worse() -> None:
    """Eight night sessions observe all 50 hydrants of a street from 20-30 m; three of them
    miss another hydrant from the same ranges. The default night model (a frame finds a
    hydrant within 19 m) weighs those misses little and keeps it; fitted to the sessions,
    which find everything at night, the three misses delete it."""
    gone = MapObject("hydrant-x", "hydrant", llh(3.0, 60.0))
    night = Pass(tuple(np.linspace(30.0, 20.0, 15)), (0.2,) * 15, 0.6, "night")
    base, sessions = _street(8, "night", gone, 3, night)
    fixed = Params(delete_rule="evidence", existence=ExistenceParams(fit_min_trials=0))
    assert replay(base, sessions, fixed).deletes == []
    fitted = replay(base, sessions, EVIDENCE)
    assert fitted.deletes == ["hydrant-x"]
    assert all(status(fitted.objects, o.object_id) == "active" for o in base[:-1])


def test_a_class_the_sessions_say_little_about_is_not_deleted_on_two_misses() -> None:
    """The same street by day, and the only landmark on it missed twice from close by: the
    constants (a landmark is seen like anything else) delete it; fitted, the sessions have
    shown how well hydrants are seen, not landmarks, so two misses are not enough."""
    landmark = MapObject("landmark-1", "landmark", llh(3.0, 60.0))
    base, sessions = _street(8, "day", landmark, 2, close_day())
    fixed = Params(delete_rule="evidence", existence=ExistenceParams(fit_min_trials=0))
    assert replay(base, sessions, fixed).deletes == ["landmark-1"]
    assert replay(base, sessions, EVIDENCE).deletes == []
    # five such misses are enough even so (each counts for less: a class that is never seen
    # may be one the perception does not see)
    base, sessions = _street(8, "day", landmark, 5, close_day())
    assert replay(base, sessions, EVIDENCE).deletes == ["landmark-1"]


def test_a_cluster_most_facing_sessions_did_not_see_stays_pending() -> None:
    """Eight sessions drive the same street; a "cone" 30 m ahead that only the last three
    report (an error some passes repeat) is not added: five sessions before them faced the
    place and saw nothing. One that the last five report is added (at the third of them, 3 of
    6 facing sessions). Without views (nothing says who faced it) three are enough."""
    def drives(n_seeing: int, with_views: bool = True) -> list[SessionEvidence]:
        out = []
        for i in range(8):
            obs = (Observation(f"s{i}:cone:0", f"s{i}", "d", i, "cone", llh(3.0, 30.0),
                               n_frames=6),) if i >= 8 - n_seeing else ()
            out.append(SessionEvidence(f"s{i}", i, obs, views=_views("day") if with_views
                                       else None))
        return out
    assert replay([], drives(3), Params()).adds == []
    assert replay([], drives(3), Params(delete_rule="evidence")).adds == []
    assert [o.support for o in replay([], drives(5), Params()).adds] == [5]
    assert [o.support for o in replay([], drives(3), Params(add_min_share=0.0)).adds] == [3]
    assert [o.support for o in replay([], drives(3, with_views=False), Params()).adds] == [3]


def _car_box(n_cam: float, cam_up_m: float, K: np.ndarray) -> tuple[np.ndarray, float]:
    """The box (xyxy px) and depth (m, its near face) of a parked car 1.5 m tall, east 0.9 to
    2.7 m and north 23.8 to 28.2 m, seen from a camera ``cam_up_m`` up at (0, ``n_cam``)
    looking north (as the detector sees it: from where the camera truly is)."""
    corners = np.array([[e, n, u] for e in (0.9, 2.7) for n in (23.8, 28.2) for u in (0.0, 1.5)])
    x, y, z = corners[:, 0], cam_up_m - corners[:, 2], corners[:, 1] - n_cam
    u, v = K[0, 0] * x / z + K[0, 2], K[1, 1] * y / z + K[1, 2]
    return np.array([u.min(), v.min(), u.max(), v.max()]), float(z.min())


def test_an_object_behind_a_parked_car_is_not_faced_when_the_phone_height_is_off() -> None:
    """A post (centre 1.1 m up) stands 2 m behind a parked car: the phone, truly 1.4 m up,
    sees the car in front of it in every keyframe and cannot see the post. Its reported
    height is 4 m too high (phone heights after the map-aided correction are several metres
    off: docs/algorithm.md), so the post's projection lands below the car's box, further
    than the 1.5 m pose margin grows it. The box grown up and down by the height's own
    uncertainty (``Occluders.height_sigma_m``) still hides it: the post collects no pass, and
    two such sessions do not delete it (the benchmark's post-060 and post-061)."""
    K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 180.0], [0.0, 0.0, 1.0]])
    n = np.arange(0.0, 20.0, 1.0)
    boxes = [_car_box(float(v), 1.4, K) for v in n]
    base = _views("day")
    views = ViewTrack(np.array([llh(0.0, float(v), 1.4 + 4.0) for v in n]),
                      base.ned_from_camera, K, 640, 360, np.arange(len(n), dtype=np.int64),
                      np.array([b for b, _ in boxes]), np.array([d for _, d in boxes]), 40.0,
                      "day")
    post = MapObject("post-1", "post", llh(2.0, 30.0, 1.1))
    beside = MapObject("post-2", "post", llh(-4.0, 30.0, 1.1))  # nothing in front of it
    passes = visible_passes([post, beside], views, EVIDENCE)
    assert "post-1" not in passes and passes["post-2"].n_frames >= 15
    # grown by the horizontal pose margin only (the test before), the post was faced in
    # every keyframe in its range: a full-weight miss from 30-11 m in daylight
    occ = Occluders(views.occ_frame, views.occ_box_xyxy, views.occ_depth_m, fx=500.0,
                    height_sigma_m=1.5)
    assert frames_seeing(np.array([post.llh]), views.position_llh, views.ned_from_camera, K,
                         640, 360, max_depth_m=30.0, occluders=occ)[0] >= 15
    evid = [SessionEvidence(f"s{i}", i, (), views=views) for i in range(2)]
    d = replay([post, beside], evid, _unchecked(EVIDENCE))
    assert d.deletes == ["post-2"]
    # without the car in the detections, the post is faced and goes too
    bare = [SessionEvidence(f"s{i}", i, (), views=_views("day")) for i in range(2)]
    assert replay([post, beside], bare, _unchecked(EVIDENCE)).deletes == [
        "post-1", "post-2"]


def _unchecked(params: Params) -> Params:
    """``params`` without the detection fit and the session check (two constructed sessions
    that see nothing would be judged blind by it)."""
    return replace(params, existence=replace(params.existence, fit_min_trials=0),
                   session_check=CheckParams(enabled=False))
