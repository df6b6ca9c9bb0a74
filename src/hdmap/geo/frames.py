"""Rotations between the camera, body (device) and local NED frames; magnetic declination.

Frames (docs/conventions.md has the table and figures):

* **camera** -- OpenCV: x right in the image, y down in the image, z forward along the optical
  axis. Metres.
* **body** -- the phone's device frame as Android and the bundle define it: x to the right edge
  of the screen in portrait, y to the top edge, z out of the screen towards the user.
* **NED** -- local tangent frame at a geodetic point: x north, y east, z down. Metres.
* **ENU** (Android's world frame) -- x east, y north, z up. **NWU** (iOS x-north-z-vertical)
  -- x north, y west, z up.

Matrices are named ``a_from_b`` with ``v_a = a_from_b @ v_b``.
"""

from __future__ import annotations

import datetime as dt
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hdmap.geo.rotations import matrix_from_quat, rot_x, rot_y, rot_z

F64 = NDArray[np.float64]
Mount = Literal["portrait", "portrait_upside_down", "landscape_top_left", "landscape_top_right",
                "matrix"]

#: NED coordinates of ENU axes: NED = NED_FROM_ENU @ ENU.
NED_FROM_ENU: F64 = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
#: NED coordinates of NWU axes (iOS reference frame x north, z up).
NED_FROM_NWU: F64 = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])

# Columns are the camera's x (image right), y (image down), z (forward, out of the back of the
# phone for the rear camera) expressed in the body frame.
_BODY_FROM_CAMERA: dict[str, F64] = {
    # upright phone, top edge up: image right = body +x, image down = body -y
    "portrait": np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]),
    "portrait_upside_down": np.array([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]),
    # phone turned 90 deg counter-clockwise (seen from the screen): top edge points left;
    # image right = body -y, image down = body -x
    "landscape_top_left": np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
    # turned 90 deg clockwise: top edge points right; image right = body +y, down = body +x
    "landscape_top_right": np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
}


def body_from_camera(mount: Mount, matrix: ArrayLike | None = None) -> F64:
    """Rotation camera -> body for the rear camera in a given phone mount.

    ``mount`` names how the phone is held while the image is upright on screen; with
    ``"matrix"``, ``matrix`` is the explicit 3x3 ``body_from_camera`` (checked orthonormal).
    """
    if mount == "matrix":
        if matrix is None:
            raise ValueError("mount 'matrix' needs an explicit body_from_camera matrix")
        m = np.asarray(matrix, dtype=np.float64)
        if m.shape != (3, 3) or not np.allclose(m @ m.T, np.eye(3), atol=1e-6) or not np.isclose(
                np.linalg.det(m), 1.0, atol=1e-6):
            raise ValueError("body_from_camera must be a 3x3 rotation matrix (det +1)")
        return m
    try:
        return _BODY_FROM_CAMERA[mount].copy()
    except KeyError:
        raise ValueError(f"unknown camera mount {mount!r}") from None


def ned_from_body_quat_ned(q_wxyz: ArrayLike) -> F64:
    """(N, 4) quaternions that rotate body vectors into NED -> (N, 3, 3) ``ned_from_body``."""
    return matrix_from_quat(q_wxyz)


def ned_from_body_quat_enu(q_wxyz: ArrayLike) -> F64:
    """Android rotation vector as a quaternion (body -> world ENU) -> ``ned_from_body``."""
    return NED_FROM_ENU @ matrix_from_quat(q_wxyz)


def ned_from_body_quat_nwu(q_wxyz: ArrayLike) -> F64:
    """iOS CMAttitude quaternion in x-north-z-vertical (body -> NWU) -> ``ned_from_body``."""
    return NED_FROM_NWU @ matrix_from_quat(q_wxyz)


def enu_from_body_android_orientation(azimuth_rad: ArrayLike, pitch_rad: ArrayLike,
                                      roll_rad: ArrayLike) -> F64:
    """Invert Android ``SensorManager.getOrientation`` -> ``enu_from_body`` (N, 3, 3).

    getOrientation reads ``R = enu_from_body`` as azimuth = atan2(R01, R11),
    pitch = asin(-R21), roll = atan2(-R20, R22); this is the unique R with
    R = Rz(-azimuth) @ Rx(-pitch) @ Ry(roll) (angles in radians, azimuth clockwise from north
    seen from above, i.e. about -z of ENU).
    """
    return rot_z(-np.asarray(azimuth_rad)) @ rot_x(-np.asarray(pitch_rad)) @ rot_y(
        np.asarray(roll_rad))


def ned_from_body_android_orientation_deg(apr_deg: ArrayLike) -> F64:
    """(N, 3) azimuth, pitch, roll in degrees (GnssLogger ``OrientationDeg`` yaw, pitch, roll)
    -> ``ned_from_body`` (N, 3, 3)."""
    a = np.radians(np.asarray(apr_deg, dtype=np.float64))
    return NED_FROM_ENU @ enu_from_body_android_orientation(a[..., 0], a[..., 1], a[..., 2])


def ned_from_body(values: ArrayLike, convention: str) -> F64:
    """Attitude samples in a reader's ``convention`` -> (N, 3, 3) ``ned_from_body``.

    Conventions: ``quat_ned_from_body``, ``quat_enu_from_body`` (Android rotation vector,
    Sensor Logger on Android), ``quat_nwu_from_body`` (Sensor Logger on iOS),
    ``android_orientation_deg`` (GnssLogger ``OrientationDeg``). The heading stays in the
    reference the source used (magnetic or true): see :func:`true_from_magnetic`.
    """
    v = np.asarray(values, dtype=np.float64)
    if convention == "quat_ned_from_body":
        return ned_from_body_quat_ned(v)
    if convention == "quat_enu_from_body":
        return ned_from_body_quat_enu(v)
    if convention == "quat_nwu_from_body":
        return ned_from_body_quat_nwu(v)
    if convention == "android_orientation_deg":
        return ned_from_body_android_orientation_deg(v)
    raise ValueError(f"unknown attitude convention {convention!r}")


def declination_deg(lat_deg: float, lon_deg: float, height_m: float,
                    when: dt.datetime | dt.date) -> float:
    """Magnetic declination (degrees, positive = magnetic north lies east of true north) from
    the World Magnetic Model (WMM-2025, via pygeomag) at a WGS84 point and date."""
    from pygeomag import GeoMag

    day = when.date() if isinstance(when, dt.datetime) else when
    year_start = dt.date(day.year, 1, 1)
    days = (dt.date(day.year + 1, 1, 1) - year_start).days
    decimal_year = day.year + (day - year_start).days / days
    result = GeoMag().calculate(glat=lat_deg, glon=lon_deg, alt=height_m / 1000.0,
                                time=decimal_year, allow_date_outside_lifespan=True)
    return float(result.d)


def true_from_magnetic(declination: float) -> F64:
    """``ned_true_from_ned_magnetic``: rotation about down by the declination (degrees, east
    positive). Apply as ``ned_from_body_true = true_from_magnetic(d) @ ned_from_body_mag``."""
    return rot_z(np.radians(declination))
