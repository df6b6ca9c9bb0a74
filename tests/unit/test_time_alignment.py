"""Time alignment: GNSS interpolated in metres, attitude by slerp, unusable frames marked."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hdmap.bundle.example import ORIGIN_LLH, T0_NS
from hdmap.bundle.open import load_session
from hdmap.geo.geodesy import enu_from_geodetic
from hdmap.geo.rotations import rot_z
from hdmap.geo.tracks import interpolate_positions, slerp_rotations
from tests.helpers import drop_rows


def test_positions_interpolated_in_metres() -> None:
    # two fixes 0.1 degree of longitude apart at 60 N: the midpoint in metres, not degrees,
    # sits on the straight line (a degree midpoint would differ by centimetres off-axis)
    t = np.array([0, 1_000_000_000], dtype=np.int64)
    llh = np.array([[60.0, 10.0, 0.0], [60.05, 10.1, 0.0]])
    s = interpolate_positions(t, llh, np.array([500_000_000]), max_gap_ns=2_000_000_000)
    enu = enu_from_geodetic(s.values, llh[0])
    end = enu_from_geodetic(llh[1], llh[0])
    assert s.usable.all()
    assert np.allclose(enu[0], end / 2, atol=1e-6)


def test_gap_and_outside_marked_unusable() -> None:
    t = np.array([0, 1, 5, 6], dtype=np.int64) * 1_000_000_000
    llh = np.column_stack([np.linspace(51, 51.001, 4), np.full(4, -114.0), np.zeros(4)])
    q = np.array([-1, 0, 0, 3, 5, 7], dtype=np.int64) * 1_000_000_000
    s = interpolate_positions(t, llh, q, max_gap_ns=2_000_000_000)
    assert s.reason.tolist() == ["before_track", "", "", "track_gap", "", "after_track"]
    assert s.usable.tolist() == [False, True, True, False, True, False]


def test_slerp_midway() -> None:
    t = np.array([0, 1_000_000_000], dtype=np.int64)
    R = np.stack([rot_z(0.0), rot_z(np.radians(90.0))])
    s = slerp_rotations(t, R, np.array([250_000_000]), max_gap_ns=2_000_000_000)
    assert np.allclose(s.values[0], rot_z(np.radians(22.5)), atol=1e-12)


def test_example_bundle_frame_poses(bundle: Path) -> None:
    from hdmap.pipeline.poses import frame_poses

    s = load_session(bundle)
    fp = frame_poses(s)
    assert fp.usable.all()
    # frames at 0.1 s + k * 0.2 s while driving east at 10 m/s
    enu = enu_from_geodetic(fp.position_llh, np.array(ORIGIN_LLH))
    expected_e = 10.0 * (fp.t_ns - T0_NS) / 1e9
    assert np.allclose(enu[:, 0], expected_e, atol=1e-3)
    assert np.allclose(enu[:, 1:], 0.0, atol=1e-3)
    # magnetic heading corrected by the WMM declination: the optical axis points due east
    assert 12.0 < fp.declination_deg < 15.0
    assert np.allclose(fp.ned_from_camera[:, :, 2], [0.0, 1.0, 0.0], atol=1e-9)


def test_frames_in_gnss_gap_are_unusable(bundle: Path) -> None:
    from hdmap.pipeline.poses import frame_poses

    drop_rows(bundle / "gnss.csv", range(10, 58))
    fp = frame_poses(load_session(bundle))
    assert not fp.usable.all() and fp.usable.any()
    assert set(fp.reason[~fp.usable]) == {"gnss_track_gap"}


def test_declination_override(bundle: Path) -> None:
    from hdmap.pipeline.poses import frame_poses

    fp = frame_poses(load_session(bundle), declination=0.0)
    assert fp.declination_deg == 0.0
    # without the correction the heading is off by the declination (about 13 degrees)
    fwd = fp.ned_from_camera[0, :, 2]
    assert abs(np.degrees(np.arctan2(fwd[1], fwd[0])) - 90.0) > 10.0
