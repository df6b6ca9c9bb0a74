"""Ground-plane ranging in ``OnnxPerception`` through a camera with strong radial distortion,
checked against an independent computation: OpenCV projects known ground points through the
lens, and ``cv2.undistortPoints`` plus a ray-plane intersection written here ranges them back."""

from __future__ import annotations

import cv2
import numpy as np

from hdmap.bundle.model import Intrinsics, Session
from hdmap.perception.detector import Boxes
from hdmap.perception.onnx import OnnxPerception
from hdmap.ports import Detections, FramePoses

K = np.array([[420.0, 0.0, 330.0], [0.0, 420.0, 175.0], [0.0, 0.0, 1.0]])
DIST = (-0.38, 0.16, 0.001, -0.0015, -0.03)  # radtan k1 k2 p1 p2 k3: strong barrel
HEIGHT_M = 1.5
# level camera looking north: x right = east, y down = down, z forward = north
NED_FROM_CAMERA = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def _session() -> Session:
    intr = Intrinsics(640, 360, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]),
                      float(K[1, 2]), "radtan", DIST)
    return Session("native", "", {"session_id": "s"}, intrinsics=intr)


def _poses() -> FramePoses:
    return FramePoses(np.zeros(1, np.int64), np.zeros((1, 3)), NED_FROM_CAMERA[None],
                      np.ones(1, bool), np.array([""]), 0.0)


def _ranged(xyxy: np.ndarray, cls: str) -> Detections:
    """``OnnxPerception``'s ranging of these (distorted-image) boxes of one class, with no
    depth model, in the level camera of :func:`_poses`."""
    boxes = Boxes(xyxy, np.full(len(xyxy), 0.9, np.float32), np.zeros(len(xyxy), np.int64),
                  np.array([cls] * len(xyxy)))
    perception = OnnxPerception(detector=None, depth=None)  # type: ignore[arg-type]
    det = perception._range(_session(), 0, np.zeros((360, 640, 3), np.uint8), boxes, _poses(),
                            HEIGHT_M)
    assert det is not None
    return det


def _feet_camera() -> np.ndarray:
    """Ground points (camera frame, metres) from the image centre to its far corners."""
    x = np.array([-4.8, -3.0, 0.0, 2.5, 6.0, -4.5, 5.5])
    z = np.array([6.0, 9.0, 15.0, 4.0, 7.0, 25.0, 12.0])
    return np.column_stack([x, np.full(len(x), HEIGHT_M), z])


def test_ground_ranging_through_strong_distortion_matches_opencv() -> None:
    feet = _feet_camera()
    px, _ = cv2.projectPoints(feet, np.zeros(3), np.zeros(3), K, np.array(DIST))
    foot_px = px.reshape(-1, 2)
    assert (foot_px[:, 0] > 0).all() and (foot_px[:, 0] < 640).all()
    assert (foot_px[:, 1] > 0).all() and (foot_px[:, 1] < 360).all()
    # boxes in the distorted image whose bottom-centre is the foot; widths differ per side
    half_w = np.linspace(6.0, 30.0, len(feet))
    xyxy = np.column_stack([foot_px[:, 0] - half_w, foot_px[:, 1] - 60.0,
                            foot_px[:, 0] + half_w, foot_px[:, 1]]).astype(np.float32)
    det = _ranged(xyxy, "hydrant")
    # independent: OpenCV undistorts the foot pixel to a normalised ray; the ray meets the
    # ground HEIGHT_M below the camera (camera y is down for this level camera)
    ray = cv2.undistortPoints(foot_px.reshape(-1, 1, 2).astype(np.float64), K,
                              np.array(DIST)).reshape(-1, 2)
    expected_z = HEIGHT_M / ray[:, 1]
    np.testing.assert_allclose(det.depth_m, expected_z, rtol=1e-6)
    # and both land on the true ground points (OpenCV's default solver stops after a few
    # iterations: 0.15 % at this lens's edge)
    np.testing.assert_allclose(det.depth_m, feet[:, 2], rtol=2e-3)
    # the distortion matters here: a pinhole reading of the same pixels is far off
    pinhole_z = HEIGHT_M * K[1, 1] / (foot_px[:, 1] - K[1, 2])
    assert np.max(np.abs(pinhole_z / feet[:, 2] - 1)) > 0.1
    # the box handed back is the detector's own, untouched
    np.testing.assert_array_equal(det.box_xyxy, xyxy.astype(np.float64))


def test_height_ranging_of_hanging_classes_through_strong_distortion_matches_opencv() -> None:
    """Traffic light heads 5.0 m above the road (``RangingOptions.height_classes``) seen
    through the same lens: the ray through each box's centre meets that height at the true
    depth; a head too near the horizon falls back to the learned depth (none here: NaN)."""
    above = 5.0 - HEIGHT_M
    heads = np.array([[-4.0, -above, 12.0], [3.0, -above, 20.0], [6.0, -above, 30.0],
                      [0.5, -above, 9.0], [1.0, -0.1, 60.0]])  # the last: nearly level
    px, _ = cv2.projectPoints(heads, np.zeros(3), np.zeros(3), K, np.array(DIST))
    c = px.reshape(-1, 2)
    assert (c[:, 1] > 0).all()
    xyxy = np.column_stack([c[:, 0] - 8, c[:, 1] - 20, c[:, 0] + 8, c[:, 1] + 20]).astype(
        np.float32)
    det = _ranged(xyxy, "traffic_light")
    ray = cv2.undistortPoints(c.reshape(-1, 1, 2).astype(np.float64), K,
                              np.array(DIST)).reshape(-1, 2)
    np.testing.assert_allclose(det.depth_m[:4], above / -ray[:4, 1], rtol=1e-6)
    np.testing.assert_allclose(det.depth_m[:4], heads[:4, 2], rtol=3e-3)
    assert np.isnan(det.depth_m[4])  # rises 0.1 m in 60 m: not ranged by height
