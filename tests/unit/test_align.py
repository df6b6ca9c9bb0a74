"""Map-aided correction, occlusion by detections, and the duplicate guard: known answers."""

from __future__ import annotations

import numpy as np

from hdmap.geo.geodesy import enu_from_geodetic, geodetic_from_enu
from hdmap.geo.visibility import Occluders, frames_seeing
from hdmap.mapping.align import align_session
from hdmap.mapping.promote import promote
from hdmap.mapping.types import Candidate, MapObject, Observation, Params

ORIGIN = np.array([51.0466, -114.0719, 1048.0])
RNG = np.random.default_rng(7)


def _llh(e: float, n: float, u: float = 0.0) -> tuple[float, float, float]:
    p = geodetic_from_enu(np.array([e, n, u]), ORIGIN)
    return float(p[0]), float(p[1]), float(p[2])


def test_recovers_bias_and_heading_error() -> None:
    """Objects along a drive east; the phone is 3 m east / 2 m south off and its heading 3
    degrees off (counter-clockwise); the correction must bring observations within 0.2 m."""
    objs, obs = [], []
    eps = np.radians(3.0)
    rot = np.array([[np.cos(eps), -np.sin(eps)], [np.sin(eps), np.cos(eps)]])
    bias = np.array([3.0, -2.0])
    for i in range(60):
        t = i * 1.0
        cam = np.array([10.0 * t, 0.0])
        true = cam + np.array([15.0 + RNG.uniform(0, 10), RNG.choice([-9.0, 9.0])])
        objs.append(MapObject(f"o{i}", "post", _llh(*true)))
        seen = cam + bias + rot @ (true - cam) + RNG.normal(0, 0.05, 2)
        v = seen - (cam + bias)
        obs.append(Observation(f"s:{i}", "s", "d", int(t * 1e9), "post", _llh(*seen),
                               view_en_m=(float(v[0]), float(v[1]))))
    before = _errors(obs, objs)
    out, al = align_session(obs, objs, query_t_ns=np.array([30_000_000_000]))
    after = _errors(out, objs)
    assert np.median(before) > 2.5
    assert np.max(after) < 0.2
    assert np.allclose(al.bias_en_m[0], -bias, atol=0.3)
    assert abs(al.heading_rad[0] + eps) < np.radians(0.5)


def test_without_map_partners_nothing_moves() -> None:
    obs = [Observation("s:0", "s", "d", 0, "cone", _llh(5, 5))]
    out, al = align_session(obs, [MapObject("o", "post", _llh(5, 5))])
    assert out[0].llh == obs[0].llh and al.pairs == 0


def _errors(obs: list[Observation], objs: list[MapObject]) -> np.ndarray:
    o = enu_from_geodetic(np.array([x.llh for x in obs]), ORIGIN)[:, :2]
    m = enu_from_geodetic(np.array([x.llh for x in objs]), ORIGIN)[:, :2]
    return np.linalg.norm(o - m, axis=1)


def test_occluder_hides_object_behind_it_not_in_front() -> None:
    K = np.array([[500.0, 0, 320], [0, 500.0, 180], [0, 0, 1]])
    R = np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]])  # camera looks north
    cam = np.array([ORIGIN])
    behind = np.array([_llh(0, 20, 0)])
    counts = frames_seeing(behind, cam, R[None], K, 640, 360)
    assert counts[0] == 1
    car = Occluders(np.array([0]), np.array([[280.0, 150, 360, 210]]), np.array([12.0]),
                    fx=500.0)
    assert frames_seeing(behind, cam, R[None], K, 640, 360, occluders=car)[0] == 0
    far_car = Occluders(np.array([0]), np.array([[280.0, 150, 360, 210]]), np.array([30.0]))
    assert frames_seeing(behind, cam, R[None], K, 640, 360, occluders=far_car)[0] == 1


def test_duplicate_guard_keeps_mislocated_sightings_pending() -> None:
    params = Params()
    existing = MapObject("o1", "post", _llh(0, 0), support=5, seen_by=frozenset({"x"}))
    near = [Candidate(Observation(f"s{i}:p", f"s{i}", "d", i, "post", _llh(4.0, 0.1 * i)))
            for i in range(4)]
    adds, pending = promote(near, params, [existing])
    assert adds == [] and len(pending) == 4
    # the same sessions saw the existing object too: then it is a genuinely new neighbour
    seen = MapObject("o1", "post", _llh(0, 0), support=5,
                     seen_by=frozenset(f"s{i}" for i in range(4)))
    adds, pending = promote(near, params, [seen])
    assert len(adds) == 1 and pending == []
