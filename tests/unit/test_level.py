"""Levelling the attitude (hdmap.geo.level) on synthetic drives built with scipy's
rotations (an independent library): the tilt error of a reported attitude is found from the
accelerometer and GNSS velocity and removed; the gyro-aided smoothing removes the attitude's
jitter without lagging behind a turn; inputs that disagree give no correction."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hdmap.geo.level import (
    GRAVITY_MPS2,
    LevelOptions,
    estimate_tilt,
    gnss_velocity_ned,
    gyro_smoothed,
    levelled,
)

HZ = 100


def _drive(seconds: float = 60.0, seed: int = 0) -> dict[str, np.ndarray]:
    """A car accelerating, braking and turning; a phone on the windscreen (pitched down 5
    degrees, rolled 2); true ned_from_body, the accelerometer (with gravity) and gyro."""
    rng = np.random.default_rng(seed)
    t = np.arange(0, seconds, 1 / HZ)
    speed = 10 + 3 * np.sin(2 * np.pi * t / 20)  # m/s
    yaw_rate = np.radians(25) * (np.sin(2 * np.pi * t / 15) > 0.8)  # turns of 25 deg/s
    yaw = np.cumsum(yaw_rate) / HZ
    v = np.column_stack([speed * np.cos(yaw), speed * np.sin(yaw), np.zeros_like(t)])
    a = np.gradient(v, t, axis=0)
    mount = Rotation.from_euler("yxz", [-5, 2, 0], degrees=True)
    true = Rotation.from_euler("z", yaw[:, None]) * mount  # ned_from_body
    f_ned = a - np.array([0.0, 0.0, GRAVITY_MPS2])
    accel = true.inv().apply(f_ned) + rng.normal(0, 0.05, (len(t), 3))
    w_ned = np.column_stack([np.zeros_like(t), np.zeros_like(t), yaw_rate])
    gyro = true.inv().apply(w_ned) + rng.normal(0, 0.002, (len(t), 3))
    return {"t_ns": (t * 1e9).astype(np.int64), "true": true.as_matrix(), "accel": accel,
            "gyro": gyro, "v": v, "speed": speed, "bearing": np.degrees(yaw)}


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees((Rotation.from_matrix(a) * Rotation.from_matrix(b).inv()).magnitude())


def test_a_constant_tilt_error_is_found_and_removed() -> None:
    d = _drive()
    theta = np.radians([0.6, -0.3])  # north, east
    err = Rotation.from_rotvec([theta[0], theta[1], 0.0])
    reported = (err * Rotation.from_matrix(d["true"])).as_matrix()
    gnss = slice(None, None, HZ // 10)  # GNSS at 10 Hz
    tilt = estimate_tilt(d["t_ns"], d["accel"], reported, d["t_ns"][gnss], d["v"][gnss])
    assert tilt is not None and len(tilt.t_ns) >= 3  # 30 s windows overlapping by half
    est = tilt.at(d["t_ns"])
    assert np.abs(np.degrees(est - theta)).max() < 0.05
    fixed = levelled(reported, est)
    assert np.median(_angle_deg(fixed, d["true"])) < 0.05
    assert np.median(_angle_deg(reported, d["true"])) == pytest.approx(0.67, abs=0.01)


def test_accelerometer_in_g_units_gives_no_correction() -> None:
    d = _drive(30.0)
    tilt = estimate_tilt(d["t_ns"], d["accel"] / GRAVITY_MPS2, d["true"], d["t_ns"], d["v"])
    assert tilt is None


def test_a_short_recording_gives_no_correction() -> None:
    d = _drive(2.0)
    assert estimate_tilt(d["t_ns"], d["accel"], d["true"], d["t_ns"], d["v"],
                         LevelOptions()) is None


def test_gyro_smoothing_removes_jitter_and_keeps_the_turns() -> None:
    d = _drive()
    rng = np.random.default_rng(1)
    jitter = Rotation.from_rotvec(np.radians(rng.normal(0, 0.3, (len(d["t_ns"]), 3))))
    reported = (jitter * Rotation.from_matrix(d["true"])).as_matrix()
    smooth = gyro_smoothed(d["t_ns"], reported, d["t_ns"], d["gyro"], 1.0)
    assert smooth is not None
    before, after = _angle_deg(reported, d["true"]), _angle_deg(smooth, d["true"])
    assert np.median(before) > 0.4 and np.median(after) < 0.1
    turning = np.abs(np.gradient(np.unwrap(np.radians(d["bearing"])))) > 0
    assert np.quantile(after[turning], 0.95) < 0.15  # no lag, not even where turns begin
    # a plain moving mean (no gyro) cuts the corners where a turn begins or ends: the gyro
    # is what keeps them
    no_gyro = gyro_smoothed(d["t_ns"], reported, d["t_ns"], np.zeros_like(d["gyro"]), 1.0)
    assert no_gyro is not None
    assert np.quantile(_angle_deg(no_gyro, d["true"])[turning], 0.95) > 1.0


def test_gyro_smoothing_needs_a_gyro_covering_the_attitude() -> None:
    d = _drive(10.0)
    half = len(d["t_ns"]) // 2
    assert gyro_smoothed(d["t_ns"], d["true"], d["t_ns"][:half], d["gyro"][:half], 1.0) is None
    assert gyro_smoothed(d["t_ns"], d["true"], d["t_ns"], d["gyro"], 0.0) is None


def test_gnss_velocity_from_positions_when_speed_is_missing() -> None:
    d = _drive(20.0)
    t = d["t_ns"][::10]
    north = np.cumsum(d["v"][::10, 0]) * 0.1
    east = np.cumsum(d["v"][::10, 1]) * 0.1
    lat = 51.0 + np.degrees(north / 6_371_000.0)
    lon = -114.0 + np.degrees(east / (6_371_000.0 * np.cos(np.radians(51.0))))
    given = gnss_velocity_ned(t, lat, lon, d["speed"][::10], d["bearing"][::10])
    derived = gnss_velocity_ned(t, lat, lon, np.full(len(t), np.nan), np.full(len(t), np.nan))
    assert np.abs(given[:, :2] - d["v"][::10, :2]).max() < 1e-9
    assert np.median(np.abs(derived[5:-5, :2] - d["v"][::10, :2][5:-5])) < 0.2


def test_levelled_simulated_sessions_point_where_the_true_camera_points(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The simulator's phones report an attitude with a tilt bias (0.5 deg sigma per
    session) and 0.3 deg jitter; their accelerometer and gyro see the true motion. Levelled
    frame poses are within 0.15 degrees of the truth in pitch (median), the raw ones not."""
    from hdmap.bundle.open import load_session
    from hdmap.lab.sim.session import SimOptions
    from hdmap.lab.sim.truth import load_cameras
    from hdmap.lab.sim.world import WorldSpec
    from hdmap.lab.sim.write import simulate
    from hdmap.pipeline.poses import frame_poses

    res = simulate(tmp_path, SimOptions(sessions=3, seed=97, fps=5.0, duration_s=40.0,
                                        render=False, train_every=0), WorldSpec(seed=97))
    cams = load_cameras(tmp_path)
    enu_to_ned = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    raw_err, lev_err = [], []
    for s in res.sessions:
        session = load_session(res.bundle(s))
        true = np.einsum("ij,njk->nik", enu_to_ned, cams[s.session_id].enu_from_camera)
        pitch_true = np.degrees(np.arcsin(-true[:, 2, 2]))
        for level, out in ((None, raw_err), (LevelOptions(), lev_err)):
            p = frame_poses(session, level=level)
            out.append(np.median(np.abs(np.degrees(np.arcsin(-p.ned_from_camera[:, 2, 2]))
                                        - pitch_true)))
            assert (p.tilt_deg is None) == (level is None)
    assert max(lev_err) < 0.15, (raw_err, lev_err)
    assert np.mean(raw_err) > 2 * np.mean(lev_err), (raw_err, lev_err)
