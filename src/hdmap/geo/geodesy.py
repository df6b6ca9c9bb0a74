"""WGS84 geodesy, vectorized: geodetic <-> ECEF <-> local NED / ENU.

Geodetic points are ``llh``: (..., 3) latitude degrees (north +), longitude degrees (east +),
ellipsoidal height metres above the WGS84 ellipsoid. ECEF is the Earth-centred, Earth-fixed
frame in metres (x through lat 0 lon 0, z through the north pole). NED is the local tangent
frame at an origin: x north, y east, z down, metres; ENU is x east, y north, z up.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

F64 = NDArray[np.float64]

WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_B = WGS84_A * (1.0 - WGS84_F)
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
WGS84_EP2 = WGS84_E2 / (1.0 - WGS84_E2)
REFINEMENTS = 2  # Bowring iterations in geodetic_from_ecef (tests pin the accuracy)


def ecef_from_geodetic(llh: ArrayLike) -> F64:
    """(..., 3) lat deg, lon deg, height m (WGS84) -> (..., 3) ECEF metres."""
    g = np.asarray(llh, dtype=np.float64)
    lat, lon, h = np.radians(g[..., 0]), np.radians(g[..., 1]), g[..., 2]
    slat, clat = np.sin(lat), np.cos(lat)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * slat * slat)
    rho = (n + h) * clat
    return np.stack([rho * np.cos(lon), rho * np.sin(lon),
                     (n * (1.0 - WGS84_E2) + h) * slat], axis=-1)


def geodetic_from_ecef(xyz: ArrayLike) -> F64:
    """(..., 3) ECEF metres -> (..., 3) lat deg, lon deg, ellipsoidal height m (WGS84).

    Bowring's method with two refinements of the latitude (sines and cosines kept as
    ratios, so one arctan per output): better than 1e-11 degrees and
    0.1 mm from the Earth's centre region out to geostationary heights.
    """
    p3 = np.asarray(xyz, dtype=np.float64)
    x, y, z = p3[..., 0], p3[..., 1], p3[..., 2]
    p = np.sqrt(x * x + y * y)
    lon = np.arctan2(y, x)
    # Parametric latitude beta, kept as (sin, cos) pairs to avoid trigonometric calls:
    # first guess tan(beta) = a z / (b p); then tan(beta) = (b / a) tan(lat).
    sb, cb = _unit(WGS84_A * z, WGS84_B * p)
    for _ in range(REFINEMENTS):
        num = z + WGS84_EP2 * WGS84_B * sb**3
        den = p - WGS84_E2 * WGS84_A * cb**3
        sb, cb = _unit(WGS84_B * num, WGS84_A * den)
    slat, clat = _unit(num, den)
    lat = np.arctan2(num, den)
    h = p * clat + z * slat - WGS84_A * np.sqrt(1.0 - WGS84_E2 * slat * slat)
    return np.stack([np.degrees(lat), np.degrees(lon), h], axis=-1)


def _unit(s: F64, c: F64) -> tuple[F64, F64]:
    r = np.atleast_1d(np.sqrt(s * s + c * c))
    r[r == 0.0] = 1.0
    inv = (1.0 / r).reshape(np.shape(s))
    return s * inv, c * inv


def ecef_from_ned_rotation(lat_deg: ArrayLike, lon_deg: ArrayLike) -> F64:
    """(..., 3, 3) ``ecef_from_ned`` at geodetic latitude/longitude (degrees)."""
    lat, lon = np.radians(np.asarray(lat_deg, float)), np.radians(np.asarray(lon_deg, float))
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    z = np.zeros_like(sl)
    # columns: north, east, down expressed in ECEF
    return np.stack([np.stack([-sl * co, -so, -cl * co], -1),
                     np.stack([-sl * so, co, -cl * so], -1),
                     np.stack([cl, z, -sl], -1)], -2)


def geodetic_from_ned(ned: ArrayLike, origin_llh: ArrayLike) -> F64:
    """(..., 3) NED metres at ``origin_llh`` ((3,) or (..., 3)) -> (..., 3) geodetic llh."""
    o = np.asarray(origin_llh, dtype=np.float64)
    R = ecef_from_ned_rotation(o[..., 0], o[..., 1])
    d = np.asarray(ned, dtype=np.float64)
    ecef = ecef_from_geodetic(o) + np.einsum("...ij,...j->...i", R, d)
    return geodetic_from_ecef(ecef)


def ned_from_geodetic(llh: ArrayLike, origin_llh: ArrayLike) -> F64:
    """(..., 3) geodetic llh -> (..., 3) NED metres in the tangent frame at ``origin_llh``."""
    o = np.asarray(origin_llh, dtype=np.float64)
    R = ecef_from_ned_rotation(o[..., 0], o[..., 1])
    d = ecef_from_geodetic(llh) - ecef_from_geodetic(o)
    return np.einsum("...ji,...j->...i", R, d)


def enu_from_geodetic(llh: ArrayLike, origin_llh: ArrayLike) -> F64:
    """(..., 3) geodetic llh -> (..., 3) ENU metres (x east, y north, z up) at the origin."""
    ned = ned_from_geodetic(llh, origin_llh)
    return np.stack([ned[..., 1], ned[..., 0], -ned[..., 2]], axis=-1)


def geodetic_from_enu(enu: ArrayLike, origin_llh: ArrayLike) -> F64:
    """(..., 3) ENU metres at ``origin_llh`` -> (..., 3) geodetic llh."""
    e = np.asarray(enu, dtype=np.float64)
    return geodetic_from_ned(np.stack([e[..., 1], e[..., 0], -e[..., 2]], axis=-1), origin_llh)
