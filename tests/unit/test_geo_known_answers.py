"""Known answers: where a phone held a stated way puts a pixel at a stated depth.

Each attitude is built here from a plain description (which way each device axis points), not
from the code under test, so a sign error in hdmap.geo cannot cancel itself out.
"""

from __future__ import annotations

import numpy as np
import pytest

from hdmap.geo import locate
from hdmap.geo.frames import (
    NED_FROM_ENU,
    body_from_camera,
    enu_from_body_android_orientation,
    ned_from_body,
)
from hdmap.geo.geodesy import ned_from_geodetic
from hdmap.geo.rotations import quat_from_matrix, rot_x, rot_y, rot_z

ORIGIN = np.array([51.0466, -114.0719, 1048.0])
K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 180.0], [0.0, 0.0, 1.0]])
CENTRE = np.array([[320.0, 180.0]])
N, E, D = np.eye(3)

# landscape, top edge to the left, upright, camera looking north: device x up, y west,
# z (out of the screen, towards the driver) south
LANDSCAPE_NORTH = np.column_stack([-D, -E, -N])
# portrait, upright, camera looking north: device x east, y up, z south
PORTRAIT_NORTH = np.column_stack([E, -D, -N])


def where(pixels: np.ndarray, depth: float, ned_from_body_: np.ndarray, mount: str) -> np.ndarray:
    R = ned_from_body_ @ body_from_camera(mount)  # type: ignore[arg-type]
    llh = locate(pixels, np.full(len(pixels), depth), K, R, ORIGIN)
    return ned_from_geodetic(llh, ORIGIN)


@pytest.mark.parametrize(("heading_deg", "direction"),
                         [(0, N), (90, E), (180, -N), (270, -E)])
def test_level_landscape_cardinal(heading_deg: float, direction: np.ndarray) -> None:
    att = rot_z(np.radians(heading_deg)) @ LANDSCAPE_NORTH
    got = where(CENTRE, 10.0, att, "landscape_top_left")
    assert np.allclose(got[0], 10.0 * direction, atol=1e-3)


def test_landscape_top_right_looking_north() -> None:
    att = np.column_stack([D, E, -N])  # device x down, y east, z south
    assert np.allclose(where(CENTRE, 10.0, att, "landscape_top_right")[0], 10 * N, atol=1e-3)


def test_pitched_down_10() -> None:
    att = rot_y(np.radians(-10.0)) @ LANDSCAPE_NORTH  # nose down about the east axis
    a = np.radians(10.0)
    got = where(CENTRE, 10.0, att, "landscape_top_left")[0]
    assert np.allclose(got, [10.0 * np.cos(a), 0.0, 10.0 * np.sin(a)], atol=1e-3)


def test_rolled_5_moves_right_pixel_down() -> None:
    att = rot_x(np.radians(5.0)) @ LANDSCAPE_NORTH  # right side down, seen from the driver
    a = np.radians(5.0)
    centre, right = where(np.array([[320.0, 180.0], [820.0, 180.0]]), 10.0, att,
                          "landscape_top_left")
    assert np.allclose(centre, 10 * N, atol=1e-3)
    assert np.allclose(right, [10.0, 10.0 * np.cos(a), 10.0 * np.sin(a)], atol=1e-3)


def test_portrait_mount() -> None:
    assert np.allclose(where(CENTRE, 10.0, PORTRAIT_NORTH, "portrait")[0], 10 * N, atol=1e-3)


@pytest.mark.parametrize("mount_att", [("landscape_top_left", LANDSCAPE_NORTH),
                                       ("portrait", PORTRAIT_NORTH)])
def test_off_centre_pixels_go_where_a_person_expects(mount_att: tuple[str, np.ndarray]) -> None:
    mount, att = mount_att
    px = np.array([[420.0, 180.0], [220.0, 180.0], [320.0, 80.0], [320.0, 280.0]])
    right, left, up, down = where(px, 10.0, att, mount)
    assert right[1] > 1.9 and abs(right[2]) < 1e-3  # east of the axis
    assert left[1] < -1.9  # west
    assert up[2] < -1.9  # up is negative down
    assert down[2] > 1.9
    for p in (right, left, up, down):
        assert p[0] == pytest.approx(10.0, abs=1e-3)


def _get_orientation(R: np.ndarray) -> tuple[float, float, float]:
    """Android SensorManager.getOrientation, transcribed from its documented formulas."""
    return (np.arctan2(R[0, 1], R[1, 1]), np.arcsin(-R[2, 1]), np.arctan2(-R[2, 0], R[2, 2]))


def test_android_orientation_inverts_get_orientation() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        az, pitch, roll = rng.uniform(-np.pi, np.pi), rng.uniform(-1.4, 1.4), rng.uniform(-3, 3)
        R = enu_from_body_android_orientation(az, pitch, roll)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.allclose(_get_orientation(R), (az, pitch, roll), atol=1e-9)


def test_android_flat_phone_top_towards_azimuth() -> None:
    # a phone flat on a table, screen up: top edge (device y) points to the azimuth
    for az, direction in ((0.0, N), (90.0, E), (180.0, -N)):
        R = ned_from_body(np.array([[az, 0.0, 0.0]]), "android_orientation_deg")[0]
        assert np.allclose(R @ [0, 1, 0], direction, atol=1e-12)
        assert np.allclose(R @ [0, 0, 1], -D, atol=1e-12)  # screen faces up


def test_quaternion_conventions_agree() -> None:
    R_enu = enu_from_body_android_orientation(0.3, -0.4, 0.2)
    q_enu = quat_from_matrix(R_enu)
    via_q = ned_from_body(q_enu[None], "quat_enu_from_body")[0]
    via_angles = ned_from_body(np.degrees([[0.3, -0.4, 0.2]]), "android_orientation_deg")[0]
    assert np.allclose(via_q, via_angles, atol=1e-12)
    assert np.allclose(via_q, NED_FROM_ENU @ R_enu, atol=1e-12)
    # iOS x-north-z-vertical: identity attitude has device x north, y west, z up
    ios = ned_from_body(np.array([[1.0, 0, 0, 0]]), "quat_nwu_from_body")[0]
    assert np.allclose(ios, np.column_stack([N, -E, -D]))


def test_matrix_mount_validation() -> None:
    with pytest.raises(ValueError, match="rotation"):
        body_from_camera("matrix", np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError):
        body_from_camera("sideways")  # type: ignore[arg-type]
    m = body_from_camera("matrix", body_from_camera("portrait"))
    assert np.allclose(m, body_from_camera("portrait"))


def test_undistort_then_locate() -> None:
    from hdmap.geo.projection import undistort_pixels

    dist = (-0.2, 0.05, 0.001, -0.001, 0.0)
    ideal = np.array([[100.0, 50.0], [600.0, 300.0], [320.0, 180.0]])
    import cv2

    norm = cv2.undistortPoints(ideal.reshape(-1, 1, 2), K, None).reshape(-1, 2)
    obj = np.column_stack([norm, np.ones(len(norm))])
    distorted, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), K, np.array(dist))
    back = undistort_pixels(distorted.reshape(-1, 2), K, "radtan", dist)
    assert np.allclose(back, ideal, atol=1e-3)
