"""Compiled per-point kernels (numba) behind ``hdmap.geo.locate``.

Same mathematics as the vectorized numpy path in ``geodesy`` and ``projection`` (pixel ->
camera (OpenCV) -> local NED at each point's own origin -> ECEF -> geodetic by Bowring with
``REFINEMENTS`` refinements), fused into one loop so no (N, 3) temporaries are made.
Units: pixels, metres, degrees; WGS84.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hdmap.geo.geodesy import REFINEMENTS, WGS84_A, WGS84_B, WGS84_E2, WGS84_EP2

_A, _B, _E2, _EP2 = WGS84_A, WGS84_B, WGS84_E2, WGS84_EP2
_NREF = REFINEMENTS
_DEG = 180.0 / math.pi
_RAD = math.pi / 180.0


@njit(cache=True, nogil=True)
def locate_per_point(px: np.ndarray, z: np.ndarray, K: np.ndarray, R: np.ndarray,
                     o: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """(N, 2) undistorted pixels, (N,) depth m, (3, 3) K, (N, 3, 3) ned_from_camera,
    (N, 3) origin llh (deg, deg, m) -> (N, 3) llh (deg, deg, m)."""
    n = z.shape[0]
    out = np.empty((n, 3))
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    for i in range(n):
        zc = z[i]
        xc = (px[i, 0] - cx) * zc / fx
        yc = (px[i, 1] - cy) * zc / fy
        dn = R[i, 0, 0] * xc + R[i, 0, 1] * yc + R[i, 0, 2] * zc
        de = R[i, 1, 0] * xc + R[i, 1, 1] * yc + R[i, 1, 2] * zc
        dd = R[i, 2, 0] * xc + R[i, 2, 1] * yc + R[i, 2, 2] * zc
        lat = o[i, 0] * _RAD
        lon = o[i, 1] * _RAD
        h0 = o[i, 2]
        sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
        nn = _A / math.sqrt(1.0 - _E2 * sl * sl)
        rho = (nn + h0) * cl
        x = rho * co - sl * co * dn - so * de - cl * co * dd
        y = rho * so - sl * so * dn + co * de - cl * so * dd
        zz = (nn * (1.0 - _E2) + h0) * sl + cl * dn - sl * dd
        out[i, 0], out[i, 1], out[i, 2] = _geodetic(x, y, zz)
    return out


@njit(cache=True, inline="always")
def _geodetic(x: float, y: float, z: float) -> tuple[float, float, float]:  # pragma: no cover
    p = math.sqrt(x * x + y * y)
    lon = math.atan2(y, x)
    sb, cb = _unit(_A * z, _B * p)
    num, den = z, p
    for _ in range(_NREF):
        num = z + _EP2 * _B * sb * sb * sb
        den = p - _E2 * _A * cb * cb * cb
        sb, cb = _unit(_B * num, _A * den)
    slat, clat = _unit(num, den)
    lat = math.atan2(num, den)
    h = p * clat + z * slat - _A * math.sqrt(1.0 - _E2 * slat * slat)
    return lat * _DEG, lon * _DEG, h


@njit(cache=True, inline="always")
def _unit(s: float, c: float) -> tuple[float, float]:  # pragma: no cover
    r = math.sqrt(s * s + c * c)
    if r == 0.0:
        return s, c
    return s / r, c / r
