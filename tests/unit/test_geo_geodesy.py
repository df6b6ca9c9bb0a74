"""Geodesy against independent libraries (pymap3d, pyproj) and round trips."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pymap3d as pm
import pytest
from pyproj import Transformer

from hdmap.geo import locate
from hdmap.geo.frames import declination_deg
from hdmap.geo.geodesy import (
    ecef_from_geodetic,
    enu_from_geodetic,
    geodetic_from_ecef,
    geodetic_from_enu,
    geodetic_from_ned,
    ned_from_geodetic,
)
from hdmap.geo.visibility import frames_seeing

RNG = np.random.default_rng(20261212)
TO_ECEF = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)
TO_LLH = Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True)


def _random_cases(n: int = 10_000) -> tuple[np.ndarray, np.ndarray]:
    origin = np.column_stack([RNG.uniform(-85, 85, n), RNG.uniform(-180, 180, n),
                              RNG.uniform(-100, 4000, n)])
    r = RNG.uniform(0, 100_000, n)  # within 100 km
    az = RNG.uniform(0, 2 * np.pi, n)
    ned = np.column_stack([r * np.cos(az), r * np.sin(az), RNG.uniform(-2000, 2000, n)])
    return origin, ned


def test_ned_to_geodetic_matches_pymap3d() -> None:
    origin, ned = _random_cases()
    ours = geodetic_from_ned(ned, origin)
    lat, lon, h = pm.ned2geodetic(ned[:, 0], ned[:, 1], ned[:, 2], origin[:, 0], origin[:, 1],
                                  origin[:, 2])
    a = np.column_stack(TO_ECEF.transform(ours[:, 1], ours[:, 0], ours[:, 2]))
    b = np.column_stack(TO_ECEF.transform(lon, lat, h))
    assert np.linalg.norm(a - b, axis=1).max() < 1e-3


def test_geodetic_matches_pyproj() -> None:
    origin, ned = _random_cases()
    ours = geodetic_from_ned(ned, origin)
    ecef = ecef_from_geodetic(origin) + np.einsum(
        "nij,nj->ni", pm_ecef_from_ned(origin), ned)
    lon, lat, h = TO_LLH.transform(ecef[:, 0], ecef[:, 1], ecef[:, 2])
    back = np.column_stack(TO_ECEF.transform(ours[:, 1], ours[:, 0], ours[:, 2]))
    theirs = np.column_stack(TO_ECEF.transform(lon, lat, h))
    assert np.linalg.norm(back - theirs, axis=1).max() < 1e-3
    # and our ECEF of geodetic agrees with pyproj's
    assert np.abs(ecef_from_geodetic(origin) - np.column_stack(
        TO_ECEF.transform(origin[:, 1], origin[:, 0], origin[:, 2]))).max() < 1e-6


def pm_ecef_from_ned(origin: np.ndarray) -> np.ndarray:
    """ecef_from_ned from pymap3d: the images of the unit N, E, D vectors."""
    cols = []
    for v in np.eye(3):
        x, y, z = pm.enu2uvw(v[1], v[0], -v[2], origin[:, 0], origin[:, 1])
        cols.append(np.column_stack([x, y, z]))
    return np.stack(cols, axis=-1)


def test_round_trip_geodetic_ned_geodetic() -> None:
    origin, ned = _random_cases()
    llh = geodetic_from_ned(ned, origin)
    again = geodetic_from_ned(ned_from_geodetic(llh, origin), origin)
    assert np.abs(again[:, :2] - llh[:, :2]).max() < 1e-9
    assert np.abs(again[:, 2] - llh[:, 2]).max() < 1e-6
    enu = enu_from_geodetic(llh, origin)
    assert np.allclose(enu[:, [1, 0]], ned[:, :2], atol=1e-6)
    assert np.abs(geodetic_from_enu(enu, origin) - llh).max() < 1e-6


def test_ecef_round_trip_extremes() -> None:
    llh = np.array([[90.0, 0.0, 0.0], [-90.0, 45.0, 100.0], [0.0, 180.0, -50.0],
                    [45.0, -120.0, 35_786_000.0]])
    back = geodetic_from_ecef(ecef_from_geodetic(llh))
    assert np.allclose(back[:, 0], llh[:, 0], atol=1e-9)
    assert np.allclose(back[:, 2], llh[:, 2], atol=1e-4)


def test_locate_shapes_agree() -> None:
    n = 50
    px = RNG.uniform(0, 640, (n, 2))
    z = RNG.uniform(1, 80, n)
    K = np.array([[500.0, 0, 320], [0, 500.0, 180], [0, 0, 1]])
    R = np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]])
    o = np.array([51.0, -114.0, 1000.0])
    one = locate(px, z, K, R, o)
    many = locate(px, z, K, np.repeat(R[None], n, 0), np.repeat(o[None], n, 0))
    mixed = locate(px, z, K, np.repeat(R[None], n, 0), o)
    assert np.allclose(one, many, atol=1e-10) and np.allclose(one, mixed, atol=1e-10)
    # independent path: camera point -> NED -> pymap3d
    cam = np.column_stack([(px[:, 0] - 320) * z / 500, (px[:, 1] - 180) * z / 500, z])
    ned = cam @ R.T
    lat, lon, h = pm.ned2geodetic(ned[:, 0], ned[:, 1], ned[:, 2], *o)
    assert np.allclose(one[:, 0], lat, atol=1e-10) and np.allclose(one[:, 1], lon, atol=1e-10)
    assert np.allclose(one[:, 2], h, atol=1e-4)


def test_locate_per_point_poses_agree_with_pymap3d() -> None:
    """The compiled per-point path (own rotation and origin per detection) against pymap3d."""
    from hdmap.geo.rotations import rot_z

    n = 2_000
    px = RNG.uniform(0, 640, (n, 2))
    z = RNG.uniform(0.2, 80, n)
    K = np.array([[480.0, 0, 330], [0, 470.0, 170], [0, 0, 1]])
    R = rot_z(RNG.uniform(0, 2 * np.pi, n)) @ np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]])
    o = np.column_stack([RNG.uniform(-80, 80, n), RNG.uniform(-180, 180, n),
                         RNG.uniform(-100, 3000, n)])
    got = locate(px, z, K, R, o)
    cam = np.column_stack([(px[:, 0] - 330) * z / 480, (px[:, 1] - 170) * z / 470, z])
    ned = np.einsum("nij,nj->ni", R, cam)
    lat, lon, h = pm.ned2geodetic(ned[:, 0], ned[:, 1], ned[:, 2], o[:, 0], o[:, 1], o[:, 2])
    assert np.allclose(got[:, 0], lat, atol=1e-10) and np.allclose(got[:, 1], lon, atol=1e-10)
    assert np.allclose(got[:, 2], h, atol=1e-4)
    shared = locate(px, z, K, R[0], o)
    assert np.allclose(shared, locate(px, z, K, np.repeat(R[:1], n, 0), o), atol=1e-12)


def test_declination_calgary_2026() -> None:
    import ppigrf

    ours = declination_deg(51.0447, -114.0719, 1045.0, dt.date(2026, 6, 1))
    be, bn, _ = ppigrf.igrf(-114.0719, 51.0447, 1.045, dt.datetime(2026, 6, 1))
    igrf = float(np.degrees(np.arctan2(np.ravel(be)[0], np.ravel(bn)[0])))
    assert ours == pytest.approx(igrf, abs=0.5)
    assert 12.5 < ours < 14.5  # about 13 degrees east, as the issue and NOAA say


def test_uncorrected_declination_error_size() -> None:
    d = np.radians(declination_deg(51.0447, -114.0719, 1045.0, dt.date(2026, 6, 1)))
    assert 20.0 * np.sin(d) == pytest.approx(4.5, abs=0.3)  # 20 m ahead -> ~4.5 m sideways


def test_visibility() -> None:
    K = np.array([[500.0, 0, 320], [0, 500.0, 180], [0, 0, 1]])
    R = np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]])  # looking north, level
    cam = np.array([[51.0, -114.0, 1000.0]])
    ahead = geodetic_from_ned(np.array([[20.0, 2.0, 1.0], [-20.0, 0, 0], [100.0, 0, 0],
                                        [20.0, 30.0, 0.0], [0.1, 0.0, 0.0]]), cam[0])
    seen = frames_seeing(ahead, cam, R[None], K, 640, 360)
    assert seen.tolist() == [1, 0, 0, 0, 0]  # ahead; behind; too far; outside; too near
    far = frames_seeing(ahead, cam, R[None], K, 640, 360, max_depth_m=150)
    assert far.tolist() == [1, 0, 1, 0, 0]


def test_single_point_inputs() -> None:
    p = ecef_from_geodetic([51.0, -114.0, 1000.0])
    assert p.shape == (3,)
    assert np.allclose(geodetic_from_ecef(p), [51.0, -114.0, 1000.0], atol=1e-9)
    assert geodetic_from_ned(np.zeros(3), np.array([51.0, -114.0, 1000.0])).shape == (3,)
