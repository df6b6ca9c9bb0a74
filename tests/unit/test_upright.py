"""Gravity-aligned detection (hdmap.perception.upright): for a camera rolled 10 degrees, the
level image shows a vertical pole vertical, the level camera ranges its foot on the ground
to the true depth, and boxes map back around the pole in the real image. Projections by
OpenCV (cv2.projectPoints), not by the code under test."""

from __future__ import annotations

import cv2
import numpy as np

from hdmap.perception.ground import ground_depth
from hdmap.perception.upright import (
    boxes_to_real,
    level_affine,
    level_camera,
    level_roll,
    warp_level,
)

K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 180.0], [0.0, 0.0, 1.0]])
H_M = 1.4
LEVEL_NORTH = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # x E, y D, z N


def _rolled(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return LEVEL_NORTH @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _project(points_ned: np.ndarray, ned_from_camera: np.ndarray) -> np.ndarray:
    cam = points_ned @ ned_from_camera  # camera coordinates (rows)
    px, _ = cv2.projectPoints(cam, np.zeros(3), np.zeros(3), K, np.zeros(5))
    return px.reshape(-1, 2)


def test_a_rolled_camera_is_turned_level() -> None:
    R = _rolled(10.0)
    theta = level_roll(R)
    assert abs(abs(np.degrees(theta)) - 10.0) < 1e-9
    Rv = level_camera(R, theta)
    np.testing.assert_allclose(Rv, LEVEL_NORTH, atol=1e-12)
    assert abs(np.degrees(level_roll(LEVEL_NORTH))) < 1e-12


def test_a_vertical_pole_is_vertical_in_the_level_image_and_ranged_true() -> None:
    R = _rolled(-9.0)
    # a pole 3 m tall, 18 m north and 2.5 m east of the camera, standing on the ground
    foot = np.array([18.0, 2.5, H_M])
    top = foot - np.array([0.0, 0.0, 3.0])
    real = _project(np.stack([foot, top]), R)
    assert abs(real[0, 0] - real[1, 0]) > 10  # leaning in the rolled image
    A = level_affine(K, level_roll(R))
    level = real @ A[:, :2].T + A[:, 2]
    assert abs(level[0, 0] - level[1, 0]) < 1e-6  # vertical once level
    box = np.array([[level[0, 0] - 4, level[1, 1], level[0, 0] + 4, level[0, 1]]])
    z = ground_depth(box, K, level_camera(R, level_roll(R)), H_M)
    assert abs(z[0] - 18.0) < 1e-6  # depth Z is the same in both cameras
    back = boxes_to_real(box, A)[0]
    for u, v in real:  # the real box holds the pole
        assert back[0] - 1e-6 <= u <= back[2] + 1e-6 and back[1] - 1e-6 <= v <= back[3] + 1e-6
    np.testing.assert_allclose([(back[0] + back[2]) / 2, (back[1] + back[3]) / 2],
                               (real[0] + real[1]) / 2, atol=1e-6)


def test_the_warped_image_shows_the_pole_upright() -> None:
    R = _rolled(12.0)
    foot, top = _project(np.array([[15.0, 0.0, H_M], [15.0, 0.0, H_M - 4.0]]), R)
    img = np.zeros((360, 640, 3), np.uint8)
    cv2.line(img, tuple(round(float(x)) for x in foot), tuple(round(float(x)) for x in top),
             (255, 255, 255), 3)
    cols_real = np.flatnonzero(img[:, :, 0].max(axis=0) > 128)
    out = warp_level(img, level_affine(K, level_roll(R)))
    cols_level = np.flatnonzero(out[:, :, 0].max(axis=0) > 128)
    assert np.ptp(cols_real) > 30 and np.ptp(cols_level) <= 5
