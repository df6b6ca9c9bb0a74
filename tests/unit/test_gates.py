"""Plausibility gates on located detections built with hdmap.geo.locate from known camera
poses: objects at known heights above the road, known sizes in metres and known distances
from the drive path (checked against pymap3d and shapely)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pymap3d
import pytest
from numpy.typing import NDArray
from shapely.geometry import LineString, Point

from hdmap.geo.geodesy import geodetic_from_ned
from hdmap.geo.projection import locate
from hdmap.geo.rotations import rot_x, rot_z
from hdmap.pipeline.gates import (
    DEFAULT_CLASS_LIMITS,
    ClassLimits,
    GateLimits,
    gate_detections,
    measure,
    path_distance,
)
from hdmap.ports import Detections

ROAD_LLH = np.array([51.0450, -114.0745, 1030.0])  # the road surface under the camera
CAM_H = 1.4
K = np.array([[500.0, 0, 320], [0, 500.0, 180], [0, 0, 1]])
WH = (640, 360)
NED_FROM_CAMERA_NORTH = np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]])  # z north, x east
Obj = tuple[str, float, float, float, float, float]


def pose(heading_deg: float = 0.0, pitch_down_deg: float = 0.0) -> NDArray[np.float64]:
    """ned_from_camera: looking ``heading_deg`` east of north, tilted down."""
    return np.asarray(rot_z(np.radians(heading_deg)) @ NED_FROM_CAMERA_NORTH
                      @ rot_x(np.radians(-pitch_down_deg)))


def camera_llh(up_error_m: float = 0.0) -> NDArray[np.float64]:
    return geodetic_from_ned(np.array([0.0, 0.0, -CAM_H - up_error_m]), ROAD_LLH)


def scene(objs: Sequence[Obj], R: NDArray[np.float64],
          cam: NDArray[np.float64] | None = None,
          ) -> tuple[Detections, NDArray[np.float64], NDArray[np.float64]]:
    """``objs``: (class, north m, east m, height of its centre above the road m, width m,
    height m). Each is projected through the pose (box centre at the projection of its
    centre, box sides its size at its depth), then located with hdmap.geo.locate."""
    cam = camera_llh() if cam is None else cam
    rows, depth = [], []
    for _, n, e, h, w, t in objs:
        p = R.T @ np.array([n, e, CAM_H - h])  # camera frame: x right, y down, z forward
        u, v = K[0, 0] * p[0] / p[2] + K[0, 2], K[1, 1] * p[1] / p[2] + K[1, 2]
        hw, ht = w * K[0, 0] / p[2] / 2, t * K[1, 1] / p[2] / 2
        rows.append([u - hw, v - ht, u + hw, v + ht])
        depth.append(p[2])
    box = np.array(rows, dtype=np.float64)
    d = np.array(depth)
    det = Detections(np.zeros(len(objs), np.int64), np.array([o[0] for o in objs]),
                     np.full(len(objs), 0.9), box, d)
    cams = np.repeat(cam[None], len(objs), axis=0)
    llh = locate(det.centre_uv(), d, K, np.repeat(R[None], len(objs), axis=0), cams)
    return det, llh, cams


def path_north(length_m: float = 60.0) -> NDArray[np.float64]:
    return geodetic_from_ned(np.column_stack([np.arange(0, length_m, 1.0),
                                              np.zeros(int(length_m)),
                                              np.full(int(length_m), -CAM_H)]), ROAD_LLH)


def run(objs: Sequence[Obj],
        R: NDArray[np.float64] | None = None,
        limits: GateLimits | None = None) -> tuple[list[bool], dict[str, int]]:
    det, llh, cams = scene(objs, pose(0, 4) if R is None else R)
    keep, counts = gate_detections(det, llh, cams, K, path_north(), limits, CAM_H, WH)
    return keep.tolist(), counts


@pytest.mark.parametrize("R", [pose(0, 0), pose(0, 6), pose(30, 3)], ids=["level",
                                                                           "pitched", "turned"])
def test_measured_height_is_the_known_height(R: NDArray[np.float64]) -> None:
    objs = [("traffic_light", 25, 3, 5.1, 0.4, 1.0), ("hydrant", 12, 4, 0.4, 0.3, 0.8),
            ("manhole", 8, -1, 0.0, 0.7, 0.7), ("pedestrian_bridge", 30, 0, 6.6, 20, 2.8)]
    det, llh, cams = scene(objs, R)
    m = measure(det, llh, cams, K, path_north(), CAM_H, WH)
    np.testing.assert_allclose(m.height_m, [5.1, 0.4, 0.0, 6.6], atol=1e-6)


def test_height_does_not_depend_on_the_gnss_height() -> None:
    objs = [("traffic_light", 25, 3, 5.1, 0.4, 1.0)]
    det, llh, cams = scene(objs, pose(0, 4), camera_llh(up_error_m=6.0))  # GNSS 6 m too high
    m = measure(det, llh, cams, K, path_north(), CAM_H, WH)
    np.testing.assert_allclose(m.height_m, [5.1], atol=1e-6)
    # a truck's camera 3 m up sees the same picture of a point 1.6 m lower relative to it
    m3 = measure(det, llh, cams, K, path_north(), 3.0, WH)
    np.testing.assert_allclose(m3.height_m, [5.1 + 1.6], atol=1e-6)


def test_height_gate_keeps_each_class_at_its_height_and_drops_the_misplaced() -> None:
    keep, counts = run([
        ("traffic_light", 25, 3, 5.1, 0.4, 1.0),  # a head 5 m up: kept
        ("traffic_light", 15, 8, 0.6, 0.4, 1.0),  # a "traffic light" at knee height
        ("hydrant", 12, 4, 0.4, 0.3, 0.8),  # on the sidewalk: kept
        ("hydrant", 20, 5, 6.0, 0.3, 0.8),  # a hydrant 6 m up (a façade figure)
        ("manhole", 8, -1, 0.0, 0.7, 0.7),  # on the road: kept
        ("manhole", 10, 2, 2.5, 0.7, 0.7),  # a "manhole" 2.5 m up
        ("cone", 12, 2, 0.35, 0.3, 0.7),  # kept
        ("pedestrian_bridge", 30, 0, 6.6, 20, 2.8),  # kept
        ("pedestrian_bridge", 30, 0, 1.0, 20, 2.8),  # a "bridge" at the road
    ])
    assert keep == [True, False, True, False, True, False, True, True, False]
    assert counts == {"hydrant:too_high": 1, "manhole:too_high": 1,
                      "pedestrian_bridge:too_low": 1, "traffic_light:too_low": 1}


def test_height_range_widens_with_distance_for_pitch_errors() -> None:
    # 1.5 degrees of pitch slack: 0.21 m at 8 m, 0.92 m at 35 m
    objs = [("hydrant", 8, 2, 1.9, 0.3, 0.8), ("hydrant", 35, 2, 1.9, 0.3, 0.8)]
    det, llh, cams = scene(objs, pose(0, 2))
    m = measure(det, llh, cams, K, path_north(), CAM_H, WH)
    np.testing.assert_allclose(m.range_m, np.hypot([8, 35], 2), atol=1e-6)
    keep, counts = gate_detections(det, llh, cams, K, path_north(), None, CAM_H, WH)
    assert keep.tolist() == [False, True] and counts == {"hydrant:too_high": 1}
    keep, _ = gate_detections(det, llh, cams, K, path_north(), GateLimits(pitch_slack_deg=0),
                              CAM_H, WH)
    assert keep.tolist() == [False, False]


def test_size_gate_from_the_box_and_the_depth() -> None:
    keep, counts = run([
        ("hydrant", 12, 4, 0.4, 0.3, 0.8),  # 0.3 x 0.8 m: kept
        ("hydrant", 20, 2, 0.5, 3.0, 0.8),  # 3 m wide at 20 m
        ("traffic_light", 15, 3, 5.1, 0.02, 1.0),  # 2 cm wide (slack 3 px = 9 cm)
        ("traffic_light", 25, 3, 5.1, 0.4, 6.0),  # 6 m tall
        ("post", 10, 3, 1.1, 0.14, 0.1),  # 10 cm tall
        ("manhole", 8, -1, 0.0, 0.7, 0.7),  # kept
    ])
    assert keep == [True, False, False, False, False, True]
    assert counts == {"hydrant:too_wide": 1, "post:too_short": 1, "traffic_light:too_narrow": 1,
                      "traffic_light:too_tall": 1}


def test_size_gate_spares_clipped_boxes_and_small_pixel_errors() -> None:
    objs = [("traffic_light", 25, 3, 5.1, 0.4, 1.0), ("post", 30, 2, 1.1, 0.14, 2.2)]
    det, llh, cams = scene(objs, pose(0, 4))
    lim = GateLimits(classes=dict(DEFAULT_CLASS_LIMITS) | {
        "traffic_light": ClassLimits((2.0, 12.0), (0.7, 2.5), (0.2, 3.5), 50.0),
        "post": ClassLimits((-0.8, 3.0), (0.14 + 1.0 * 30 / 500, 1.0), (0.4, 5.0), 50.0)})
    # 0.4 m (+ 3 px = 0.15 m) is under the 0.7 m minimum: dropped, unless the box is clipped
    keep, _ = gate_detections(det, llh, cams, K, path_north(), lim, CAM_H, WH)
    assert keep.tolist() == [False, True]  # the post is 1 px narrower than allowed: slack 3
    tight = GateLimits(classes=lim.classes, slack_px=0.5)
    keep, counts = gate_detections(det, llh, cams, K, path_north(), tight, CAM_H, WH)
    assert keep.tolist() == [False, False] and counts["post:too_narrow"] == 1
    box = det.box_xyxy.copy()
    box[0, [0, 2]] = 0.0, (box[0, 2] - box[0, 0]) / 2  # half the head left of the image
    clipped = Detections(det.frame, det.cls, det.confidence, box, det.depth_m)
    m = measure(clipped, llh, cams, K, path_north(), CAM_H, WH)
    assert m.clipped.tolist() == [True, False]
    keep, _ = gate_detections(clipped, llh, cams, K, path_north(), lim, CAM_H, WH)
    assert keep[0]


def test_path_distance_against_shapely_in_pymap3d_enu() -> None:
    rng = np.random.default_rng(3)
    t = np.linspace(0, np.pi, 40)
    path_enu = np.column_stack([80 * np.cos(t), 50 * np.sin(t), np.full(40, CAM_H)])
    path = np.column_stack(pymap3d.enu2geodetic(*path_enu.T, *ROAD_LLH))
    pts_enu = np.column_stack([rng.uniform(-120, 120, 200), rng.uniform(-40, 90, 200),
                               rng.uniform(-1, 8, 200)])
    pts = np.column_stack(pymap3d.enu2geodetic(*pts_enu.T, *ROAD_LLH))
    line = LineString(path_enu[:, :2])
    expect = np.array([line.distance(Point(p[:2])) for p in pts_enu])
    got = path_distance(pts, path)
    np.testing.assert_allclose(got, expect, atol=0.02)  # a 260 m scene: flat to 2 cm
    gaps = path.copy()
    gaps[5:9] = np.nan  # unusable frames are skipped, not joined to (0, 0)
    assert np.isfinite(path_distance(pts, gaps)).all()
    assert np.isinf(path_distance(pts[:2], np.empty((0, 3)))).all()


def test_path_gate_drops_far_detections_per_class() -> None:
    # looking 60 degrees east of north from the start of a path running north
    objs = [("manhole", 10, 17.3, 0.0, 0.7, 0.7),  # 17 m east of the path: kept
            ("post", 20, 34.6, 1.1, 0.14, 2.2),  # 35 m: kept (posts: 50 m)
            ("manhole", 20, 34.6, 0.0, 0.7, 0.7)]  # a manhole 35 m from the road
    R = pose(60, 8)
    det, llh, cams = scene(objs, R)
    m = measure(det, llh, cams, K, path_north(), CAM_H, WH)
    np.testing.assert_allclose(m.path_m, [17.3, 34.6, 34.6], atol=0.01)
    keep, counts = run(objs, R)
    assert keep == [True, True, False] and counts == {"manhole:off_path": 1}
    mask, counts = gate_detections(det, llh, cams, K, np.empty((0, 3)), None, CAM_H, WH)
    assert mask.all() and counts == {}  # no path: the path gate cannot judge


def test_first_failing_gate_counts_only_gates_asked_for_and_no_position() -> None:
    objs = [("manhole", 10, 2, 2.5, 3.0, 0.7),  # too high and too wide: counted as too_high
            ("hydrant", 12, 4, 0.4, 0.3, 0.8), ("hydrant", 12, 4, 0.4, 0.3, 0.8),
            ("unknown_thing", 10, 0, 30.0, 50.0, 50.0)]  # no limits: passes
    det, llh, cams = scene(objs, pose(0, 4))
    det = Detections(det.frame, det.cls, det.confidence, det.box_xyxy,
                     det.depth_m * np.array([1, 1, np.nan, 1]))
    keep, counts = gate_detections(det, llh, cams, K, path_north(), None, CAM_H, WH)
    assert keep.tolist() == [False, True, False, True]
    assert counts == {"hydrant:no_position": 1, "manhole:too_high": 1}
    only_size = GateLimits(gates=frozenset({"size"}))
    keep, counts = gate_detections(det, llh, cams, K, path_north(), only_size, CAM_H, WH)
    assert keep.tolist() == [False, True, False, True]
    assert counts == {"hydrant:no_position": 1, "manhole:too_wide": 1}
    empty = Detections.empty()
    keep, counts = gate_detections(empty, np.empty((0, 3)), np.empty((0, 3)), K,
                                   path_north(), None, CAM_H, WH)
    assert keep.shape == (0,) and counts == {}


def test_defaults_cover_every_class_and_are_ordered() -> None:
    from hdmap.mapping.types import CLASSES

    assert set(DEFAULT_CLASS_LIMITS) == set(CLASSES)
    for c in DEFAULT_CLASS_LIMITS.values():
        assert c.height_m[0] < c.height_m[1] and c.width_m[0] < c.width_m[1]
        assert c.tall_m[0] < c.tall_m[1] and c.path_m > 0


def test_gates_keep_the_simulators_true_objects() -> None:
    """scripts/bench_gates.py: oracle detections located as the pipeline does; the gates
    drop under 1 % of the true objects (figures for longer runs in docs/benchmarks.md)."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "scripts" / "bench_gates.py"
    r = subprocess.run([sys.executable, str(script), "--sessions", "1", "--duration", "15",
                        "--seed", "4", "--json"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["true"] > 300 and out["true_dropped_pct"] < 1.0


def test_gate_located_takes_the_pipelines_data_from_a_real_bundle() -> None:
    """On the example bundle (tests/data): camera positions, path, K, image size and camera
    height come from the session and its poses, the same answer as gate_detections."""
    from dataclasses import replace
    from pathlib import Path

    from hdmap.bundle.validate import read_session
    from hdmap.pipeline.gates import camera_height_m, gate_located
    from hdmap.pipeline.poses import frame_poses

    session = read_session(Path(__file__).resolve().parents[1] / "data" / "example_bundle")
    poses = frame_poses(session)
    k = session.intrinsics
    assert k is not None
    keys = np.flatnonzero(poses.usable)[:5]
    f = int(keys[0])
    # a hydrant-sized box on the ground 8 m ahead and one 4 m up: the real pose decides
    R = poses.ned_from_camera[f]
    rows, depth = [], []
    for h in (0.4, 4.0):
        p = R.T @ np.array([8.0 * np.cos(0.3), 8.0 * np.sin(0.3), camera_height_m(session) - h])
        # the box centre is the projection of the object's centre; 0.3 x 0.8 m at depth Z
        u, v = k.fx * p[0] / p[2] + k.cx, k.fy * p[1] / p[2] + k.cy
        rows.append([u - 0.15 * k.fx / p[2], v - 0.4 * k.fy / p[2],
                     u + 0.15 * k.fx / p[2], v + 0.4 * k.fy / p[2]])
        depth.append(p[2])
    det = Detections(np.array([f, f]), np.array(["hydrant", "hydrant"]), np.full(2, 0.9),
                     np.array(rows), np.array(depth))
    llh = locate(det.centre_uv(), det.depth_m, k.K, poses.ned_from_camera[det.frame],
                 poses.position_llh[det.frame])
    assert camera_height_m(session) == 1.4
    keep, counts = gate_located(session, poses, keys, det, llh)
    same = gate_detections(det, llh, poses.position_llh[det.frame], k.K,
                           poses.position_llh[keys], None, 1.4, (k.width, k.height))
    assert keep.tolist() == same[0].tolist() and counts == same[1]
    assert keep.tolist() == [True, False] and counts == {"hydrant:too_high": 1}
    no_height = replace(session, manifest={**session.manifest, "camera": {"mount": "x"}})
    assert camera_height_m(no_height) == 1.4 and camera_height_m(no_height, 1.2) == 1.2
    no_k = replace(session, intrinsics=None)
    assert gate_located(no_k, poses, keys, det, llh)[0].all()
