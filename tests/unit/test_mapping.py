"""The map-update engine on hand-made scenes with known ground truth."""

from __future__ import annotations

import random
from dataclasses import replace

import numpy as np
import pytest

from hdmap.geo.geodesy import enu_from_geodetic, geodetic_from_enu
from hdmap.mapping import MapObject, Observation, Params, SessionEvidence, replay, update
from hdmap.mapping.cluster import cluster_session

ORIGIN = np.array([51.0466, -114.0719, 1048.0])
VISIBLE = Params(delete_rule="visible")  # "four misses": the tests of the count rule name it


def llh(e: float, n: float, u: float = 0.0) -> tuple[float, float, float]:
    lat, lon, h = geodetic_from_enu(np.array([e, n, u]), ORIGIN)
    return float(lat), float(lon), float(h)


def obj(oid: str, cls: str, e: float, n: float) -> MapObject:
    return MapObject(object_id=oid, cls=cls, llh=llh(e, n))


def ob(session: str, cls: str, e: float, n: float, t: int, k: int = 0,
       h_acc: float = 0.0, spread: float = 0.3) -> Observation:
    cov = ((spread**2, 0, 0), (0, spread**2, 0), (0, 0, spread**2))
    return Observation(obs_id=f"{session}:{cls}:{k}", session_id=session, device_id="d-" + session,
                       t_ns=t, cls=cls, llh=llh(e, n), cov_enu_m2=cov, n_frames=10,
                       gnss_h_acc_m=h_acc)


BASE = [obj("post-1", "post", 0, 0), obj("hydrant-1", "hydrant", 20, 3),
        obj("far-post", "post", 500, 500)]


def ev(session: str, t: int, observations: list[Observation],
       visible: set[str] | None = None) -> SessionEvidence:
    return SessionEvidence(session, t, tuple(observations),
                           frozenset(visible if visible is not None else {"post-1", "hydrant-1"}))


def _passes(n: int, with_cone: int, see_post: bool = True) -> list[SessionEvidence]:
    out = []
    for i in range(n):
        obs = [ob(f"s{i}", "hydrant", 20.2, 2.9, t=100 + i)]
        if see_post:
            obs.append(ob(f"s{i}", "post", 0.3, -0.2, t=100 + i))
        if i < with_cone:
            obs.append(ob(f"s{i}", "cone", 10 + 0.2 * i, 5 - 0.1 * i, t=100 + i, k=1))
        out.append(ev(f"s{i}", 100 + i, obs))
    return out


def test_cone_seen_by_three_sessions_added_once() -> None:
    d = replay(BASE, _passes(5, with_cone=3), Params())
    cones = [o for o in d.adds if o.cls == "cone"]
    assert len(cones) == 1 and len(d.adds) == 1
    cone = cones[0]
    assert cone.support == 3 and cone.first_seen_ns == 100 and cone.last_seen_ns == 102
    e, n, _ = enu_from_geodetic(np.array(cone.llh), ORIGIN)
    assert e == pytest.approx(10.2, abs=1e-6) and n == pytest.approx(4.9, abs=1e-6)
    assert d.keeps == ["hydrant-1", "post-1"] and d.deletes == []


def test_an_added_object_moves_to_the_mean_of_every_session_that_saw_it() -> None:
    # cones at e = 10.0, 10.2, ..., 10.8 (n = 5.0 .. 4.6) from five sessions: added after three
    # at their mean (10.2, 4.9), then refined by the fourth and fifth to (10.4, 4.8); the
    # surveyed post and hydrant, seen 0.3 m off by every session, stay where the survey put them
    d = replay(BASE, _passes(5, with_cone=5), Params())
    (cone,) = [o for o in d.adds if o.cls == "cone"]
    assert cone.support == 5
    e, n, _ = enu_from_geodetic(np.array(cone.llh), ORIGIN)
    assert e == pytest.approx(10.4, abs=1e-6) and n == pytest.approx(4.8, abs=1e-6)
    post = next(o for o in d.objects if o.object_id == "post-1")
    assert post.llh == BASE[0].llh and post.support == 5
    frozen = replay(BASE, _passes(5, with_cone=5), Params(refine_added=False))
    (kept,) = [o for o in frozen.adds if o.cls == "cone"]
    e, n, _ = enu_from_geodetic(np.array(kept.llh), ORIGIN)
    assert e == pytest.approx(10.2, abs=1e-6) and n == pytest.approx(4.9, abs=1e-6)


def test_cone_seen_by_one_session_not_added() -> None:
    d = replay(BASE, _passes(5, with_cone=1), Params())
    assert d.adds == [] and len(d.candidates) == 1


def test_many_frames_of_one_session_are_one_vote() -> None:
    # one session observing the cone three times (three clusters) is still one session
    obs = [ob("s0", "cone", 10 + 0.1 * k, 5, t=100, k=k) for k in range(3)]
    d = replay(BASE, [ev("s0", 100, obs)], Params())
    assert d.adds == []


def test_removed_post_unseen_by_four_passes_is_deleted() -> None:
    d = replay(BASE, _passes(4, with_cone=0, see_post=False), VISIBLE)
    assert d.deletes == ["post-1"]
    post = next(o for o in d.objects if o.object_id == "post-1")
    assert post.status == "deleted" and post.misses == 4
    d3 = replay(BASE, _passes(3, with_cone=0, see_post=False), VISIBLE)
    assert d3.deletes == [] and d3.counters["post-1"] == 3


def test_object_never_in_view_not_deleted_unless_region_rule() -> None:
    d = replay(BASE, _passes(6, with_cone=0), Params())
    assert "far-post" not in d.deletes and d.counters["far-post"] == 0
    paper = replay(BASE, _passes(6, with_cone=0), Params(delete_rule="region"))
    assert "far-post" in paper.deletes  # the paper's rule deletes what no phone faced


def test_match_resets_misses() -> None:
    evs = [*_passes(3, with_cone=0, see_post=False), ev("s9", 200, [ob("s9", "post", 0, 0, 200)])]
    d = replay(BASE, evs, Params())
    assert d.counters["post-1"] == 0
    keep = replay(BASE, evs, Params(reset_misses_on_match=False))
    assert keep.counters["post-1"] == 3


def test_two_classes_at_one_spot_stay_apart() -> None:
    evs = []
    for i in range(3):
        evs.append(ev(f"s{i}", i, [ob(f"s{i}", "cone", 30, 1, t=i, k=1),
                                   ob(f"s{i}", "barrier", 30.1, 1, t=i, k=2),
                                   ob(f"s{i}", "hydrant", 0.2, 0.1, t=i, k=3)]))
    d = replay(BASE, evs, Params(colocated_m=0.0))
    assert sorted(o.cls for o in d.adds) == ["barrier", "cone", "hydrant"]  # hydrant != post
    assert "post-1" in d.counters and d.keeps == []


def test_a_new_class_where_a_standing_object_is_waits_until_that_object_is_gone() -> None:
    # sessions that report a "hydrant" 0.2 m from the surveyed post-1 and never the post: a
    # post called a hydrant, or the post replaced by one. Two solids cannot share a place,
    # so the hydrant waits while the post stands; the fourth miss deletes the post, and the
    # hydrant is added in the same session
    evs = [ev(f"s{i}", i, [ob(f"s{i}", "hydrant", 0.2, 0.1, t=i, k=3)], visible={"post-1"})
           for i in range(4)]
    three = replay(BASE, evs[:3], VISIBLE)
    assert three.adds == [] and three.deletes == [] and len(three.candidates) == 3
    four = replay(BASE, evs, VISIBLE)
    assert four.deletes == ["post-1"] and [o.cls for o in four.adds] == ["hydrant"]
    # a cone 0.2 m from a surveyed manhole is not held back: flat objects lie under others
    manhole = [obj("manhole-1", "manhole", 40, 0)]
    cones = [ev(f"s{i}", i, [ob(f"s{i}", "cone", 40.2, 0.1, t=i)], visible=set())
             for i in range(3)]
    assert [o.cls for o in replay(manhole, cones, Params()).adds] == ["cone"]


def test_reapplying_a_session_changes_nothing() -> None:
    evs = _passes(3, with_cone=3)
    once = update(BASE, [], evs[0].observations, evs[0].visible_ids, Params(), "s0")
    again = update(once.objects, once.candidates, evs[0].observations, evs[0].visible_ids,
                   Params(), "s0")
    assert again.applied is False
    assert again.objects == once.objects and again.candidates == once.candidates
    assert replay(BASE, evs + evs[:2], Params()).objects == replay(BASE, evs, Params()).objects


def test_result_depends_on_recording_time_not_processing_order() -> None:
    late = ev("late", 50, [ob("late", "post", 0.1, 0.1, t=50)])  # recorded first, uploaded last
    evs = [*_passes(4, with_cone=3, see_post=False), late]
    ref = replay(BASE, evs, Params())
    for seed in range(5):
        shuffled = evs[:]
        random.Random(seed).shuffle(shuffled)
        assert replay(BASE, shuffled, Params()).objects == ref.objects
    # time order matters: the early sighting of the post does not rescue it from four misses
    assert "post-1" in ref.deletes


def test_mahalanobis_gating() -> None:
    near = [ob("s0", "post", 2.5, 0, t=1, spread=0.1, h_acc=0.3)]
    assert update(BASE, [], near, set(), Params(), "s0").keeps == ["post-1"]
    gated = update(BASE, [], near, set(), Params(gating="mahalanobis"), "s0")
    assert gated.keeps == [] and len(gated.candidates) == 1
    noisy = [ob("s0", "post", 2.5, 0, t=1, spread=0.1, h_acc=3.0)]
    assert update(BASE, [], noisy, set(), Params(gating="mahalanobis"), "s0").keeps == ["post-1"]


def test_dynamic_obstacles_never_become_candidates() -> None:
    obs = [ob("s0", "dynamic_obstacle", 5, 5, t=1)]
    assert update(BASE, [], obs, set(), Params(), "s0").candidates == []


def test_cluster_session_per_class_with_outliers() -> None:
    rng = np.random.default_rng(1)
    pts, cls, frames = [], [], []
    for f in range(12):
        pts.append([10 + rng.normal(0, 0.2), 5 + rng.normal(0, 0.2), 0.5])
        cls.append("cone")
        frames.append(f)
        pts.append([10.1, 5.0, 0.5])
        cls.append("post")  # a post at the same spot: its own cluster
        frames.append(f)
    pts.append([40.0, 40.0, 0.0])
    cls.append("cone")
    frames.append(3)  # outlier
    for _ in range(5):  # five detections in ONE frame cannot make an object
        pts.append([25.0, 0.0, 0.0])
        cls.append("hydrant")
        frames.append(7)
    llhs = geodetic_from_enu(np.array(pts), ORIGIN)
    obs = cluster_session(cls, llhs, np.full(len(cls), 0.8), frames, np.arange(len(cls)) * 10,
                          "s0", "dev", Params())
    assert sorted(o.cls for o in obs) == ["cone", "post"]
    cone = next(o for o in obs if o.cls == "cone")
    e, n, _ = enu_from_geodetic(np.array(cone.llh), ORIGIN)
    assert abs(e - 10) < 0.2 and abs(n - 5) < 0.2 and cone.n_frames == 12
    assert cone.cov_enu_m2[0][0] == pytest.approx(0.04, abs=0.03)


def _approach(pole_e: float, far_bias_m: float, frames: range, cam_n0: float) -> tuple[
        list[list[float]], list[list[float]], list[int]]:
    """A camera driving north along e = 0 past a pole at (pole_e, 30): detections from far
    (before frame 10) land ``far_bias_m`` short, from near on the pole."""
    pts, cams, fr = [], [], []
    for f in frames:
        cam_n = cam_n0 + 2.0 * f
        short = far_bias_m if f < 10 else 0.0
        pts.append([pole_e, 30.0 - short, 2.0])
        cams.append([0.0, cam_n, 1.4])
        fr.append(f)
    return pts, cams, fr


def test_one_object_split_into_near_and_far_clusters_is_one_observation() -> None:
    """Ground ranging from far errs more: a session approaching a pole leaves its far frames'
    detections 4 m short of its near frames'. Those clusters never share a keyframe: one
    object, the near cluster kept. Two poles 4 m apart seen in the same frames stay two."""
    pts, cams, fr = _approach(3.0, 4.0, range(0, 14), -20.0)
    llh = geodetic_from_enu(np.array(pts), ORIGIN)
    cam = geodetic_from_enu(np.array(cams), ORIGIN)
    args = (np.full(len(fr), 0.8), fr, np.arange(len(fr)) * 10, "s0", "dev")
    obs = cluster_session(["traffic_light_pole"] * len(fr), llh, *args, Params(),
                          camera_llh=cam)
    assert len(obs) == 1
    e, n, _ = enu_from_geodetic(np.array(obs[0].llh), ORIGIN)
    assert abs(e - 3.0) < 0.1 and abs(n - 30.0) < 0.1 and obs[0].n_frames == 4  # near: 10-13
    off = Params(split_merge_m={c: 0.0 for c in Params().split_merge_m})
    assert len(cluster_session(["traffic_light_pole"] * len(fr), llh, *args, off,
                               camera_llh=cam)) == 2  # without the rule: a duplicate
    # two poles 4 m apart, both in every frame: two objects
    a, ca, fa = _approach(3.0, 0.0, range(0, 8), -20.0)
    b, cb, fb = _approach(7.0, 0.0, range(0, 8), -20.0)
    llh2 = geodetic_from_enu(np.array(a + b), ORIGIN)
    cam2 = geodetic_from_enu(np.array(ca + cb), ORIGIN)
    fr2 = fa + fb
    obs2 = cluster_session(["traffic_light_pole"] * len(fr2), llh2, np.full(len(fr2), 0.8),
                           fr2, np.arange(len(fr2)) * 10, "s0", "dev", Params(),
                           camera_llh=cam2)
    assert len(obs2) == 2


def test_a_pole_ranged_8_m_too_far_is_a_duplicate_a_post_is_not() -> None:
    # three sessions that never matched the surveyed pole (or post) report one 8 m from it:
    # for a traffic-light pole, ranged from its unlit foot at night, that is the pole itself
    # (duplicate_m 9 m); for a post (2 x 3 m) it is a new post
    for cls, expect in (("traffic_light_pole", []), ("post", ["post"])):
        base = [obj("old", cls, 0, 100)]
        evs = [ev(f"s{i}", i, [ob(f"s{i}", cls, 8.0, 100.0, t=i)], visible=set())
               for i in range(3)]
        assert [o.cls for o in replay(base, evs, Params()).adds] == expect


def test_a_cluster_that_does_not_look_like_its_class_stays_pending() -> None:
    # 25 sessions see the surveyed hydrant-1 at confidence 0.85; three of them also report
    # a "hydrant" 40 m away at 0.5 (below the 5th percentile of what they matched): pending.
    # The same three at 0.85 add it. Fewer than 20 matched observations: no floor at all.
    def sessions(n: int, conf: float) -> list[SessionEvidence]:
        out = []
        for i in range(n):
            obs = [replace(ob(f"s{i}", "hydrant", 20.1, 3.0, t=i), mean_confidence=0.85)]
            if i >= n - 3:
                obs.append(replace(ob(f"s{i}", "hydrant", 60.0, 3.0, t=i, k=1),
                                   mean_confidence=conf))
            out.append(ev(f"s{i}", i, obs, visible={"hydrant-1"}))
        return out
    assert replay(BASE, sessions(25, 0.5), Params()).adds == []
    assert [o.cls for o in replay(BASE, sessions(25, 0.85), Params()).adds] == ["hydrant"]
    assert [o.cls for o in replay(BASE, sessions(10, 0.5), Params()).adds] == ["hydrant"]
    off = Params(add_min_confidence_matches=0)
    assert [o.cls for o in replay(BASE, sessions(25, 0.5), off).adds] == ["hydrant"]
