"""Simulated drives: routes through the grid, the true camera trajectory, and what a phone
reports (GNSS with an urban-canyon error model, Android-style orientation, IMU, OBD2 speed).

Frames: world ENU (x east, y north, z up, metres, at ``World.origin_llh``); camera (OpenCV:
x right, y down, z forward); the attitude written to bundles is ``ned_from_body`` in the local
NED frame at the phone, heading relative to magnetic north. Times are Unix ns.
"""

from __future__ import annotations

import datetime as dt
import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import uniform_filter1d

from hdmap.geo.frames import NED_FROM_ENU, body_from_camera, declination_deg, true_from_magnetic
from hdmap.geo.geodesy import ecef_from_ned_rotation, geodetic_from_enu
from hdmap.geo.rotations import rot_x, rot_y, rot_z
from hdmap.lab.sim.world import ROAD_HALF_M, World

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
NED_FROM_CAMERA_NORTH = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
GRAVITY = 9.80665
FIELD_NED_UT = np.array([15.5, 0.0, 53.0])  # Calgary, magnetic frame (north, east, down)

PHONES = (  # model, horizontal field of view deg, mount
    ("Pixel 7", 68.0, "landscape_top_left"), ("Galaxy S23", 72.0, "landscape_top_left"),
    ("iPhone 14", 64.0, "landscape_top_right"), ("Pixel 6a", 70.0, "landscape_top_right"),
    ("Moto G", 62.0, "landscape_top_left"),
)


@dataclass(frozen=True, slots=True)
class GnssModel:
    """Urban-canyon GNSS error (metres, seconds): a slowly varying bias (Gauss-Markov),
    white noise, and occasional multipath jumps; the reported accuracy is honest."""

    bias_h_m: float = 2.5  # 1-sigma per horizontal axis
    bias_v_m: float = 4.0
    bias_tau_s: float = 45.0
    noise_h_m: float = 0.4
    noise_v_m: float = 0.8
    jump_rate_per_s: float = 1 / 60
    jump_m: tuple[float, float] = (5.0, 15.0)
    jump_s: tuple[float, float] = (2.0, 6.0)


@dataclass(frozen=True, slots=True)
class AttitudeModel:
    """Orientation error (degrees, seconds): slowly varying heading error and noise."""

    heading_bias_deg: float = 2.0
    heading_tau_s: float = 60.0
    tilt_bias_deg: float = 0.5
    noise_deg: float = 0.3


@dataclass(frozen=True, slots=True)
class Phone:
    device_id: str
    model: str
    width: int
    height: int
    fx: float
    cx: float
    cy: float
    mount: str
    height_m: float  # camera above the road
    pitch_down_deg: float
    yaw_deg: float
    roll_deg: float
    has_obd: bool

    def K(self) -> F64:  # noqa: N802
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fx, self.cy], [0.0, 0.0, 1.0]])


def make_phone(rng: np.random.Generator, k: int, width: int, height: int) -> Phone:
    model, hfov, mount = PHONES[k % len(PHONES)]
    fx = (width / 2) / np.tan(np.radians(hfov) / 2)
    return Phone(f"sim-phone-{k:02d}", model, width, height, round(float(fx), 3),
                 round(width / 2 + float(rng.uniform(-3, 3)), 3),
                 round(height / 2 + float(rng.uniform(-3, 3)), 3), mount,
                 round(float(rng.uniform(1.15, 1.6)), 3), round(float(rng.uniform(0, 8)), 3),
                 round(float(rng.uniform(-3, 3)), 3), round(float(rng.uniform(-2, 2)), 3),
                 bool(rng.random() < 0.5))


@dataclass(frozen=True, slots=True)
class Route:
    """A smooth path (arc length ``s`` m -> ENU x, y, heading from east, radians)."""

    s: F64
    x: F64
    y: F64
    yaw_enu: F64  # angle of travel, counter-clockwise from east
    speed_mps: float


def plan_route(world: World, rng: np.random.Generator, length_m: float,
               edge_visits: dict[tuple[int, int, int, int], int]) -> Route:
    """Drive on the right, preferring the grid edges driven least so far (``edge_visits`` is
    shared across sessions, so the sessions together cover the grid)."""
    nx, ny = len(world.street_x), len(world.avenue_y)
    node = (int(rng.integers(nx)), int(rng.integers(ny)))
    prev: tuple[int, int] | None = None
    nodes = [node]
    spacing = min(np.diff(world.street_x).min(), np.diff(world.avenue_y).min())
    for _ in range(int(length_m / spacing) + 4):
        nbrs = [(node[0] + dx, node[1] + dy) for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1))
                if 0 <= node[0] + dx < nx and 0 <= node[1] + dy < ny]
        if prev is not None and len(nbrs) > 1:
            nbrs.remove(prev)
        key = [edge_visits.get(_edge(node, n), 0) + float(rng.uniform(0, 0.9)) for n in nbrs]
        nxt = nbrs[int(np.argmin(key))]
        edge_visits[_edge(node, nxt)] = edge_visits.get(_edge(node, nxt), 0) + 1
        prev, node = node, nxt
        nodes.append(node)
    lane = float(rng.choice([1.75, 5.25]))
    pts = []
    for a, b in itertools.pairwise(nodes):
        pa = np.array([world.street_x[a[0]], world.avenue_y[a[1]]])
        pb = np.array([world.street_x[b[0]], world.avenue_y[b[1]]])
        d = (pb - pa) / np.linalg.norm(pb - pa)
        right = np.array([d[1], -d[0]])
        gap = d * (ROAD_HALF_M + 2)
        pts += [pa + gap + right * lane, pb - gap + right * lane]
    return _smooth(np.array(pts), float(rng.uniform(7.0, 11.0)), length_m)


def _edge(a: tuple[int, int], b: tuple[int, int]) -> tuple[int, int, int, int]:
    return (*min(a, b), *max(a, b))


def _smooth(pts: F64, speed: float, length_m: float, ds: float = 0.1,
            window_m: float = 9.0) -> Route:
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s_pts = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.arange(0.0, s_pts[-1], ds)
    xy = np.column_stack([np.interp(s, s_pts, pts[:, 0]), np.interp(s, s_pts, pts[:, 1])])
    xy = uniform_filter1d(xy, size=int(window_m / ds), axis=0, mode="nearest")
    xy = uniform_filter1d(xy, size=int(window_m / ds), axis=0, mode="nearest")
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    s2 = np.concatenate([[0.0], np.cumsum(step)])
    yaw = np.unwrap(np.arctan2(np.gradient(xy[:, 1]), np.gradient(xy[:, 0])))
    keep = s2 <= length_m + 50
    return Route(s2[keep], xy[keep, 0], xy[keep, 1], yaw[keep], speed)


@dataclass(frozen=True, slots=True)
class Trajectory:
    """True camera poses at ``t_ns``: world-ENU position (N, 3), ``enu_from_camera`` (N, 3, 3),
    velocity (N, 3) m/s, yaw rate rad/s (about up)."""

    t_ns: I64
    enu: F64
    enu_from_camera: F64
    vel: F64
    yaw_rate: F64


def trajectory(route: Route, phone: Phone, t0_ns: int, t_ns: I64) -> Trajectory:
    s = (t_ns - t0_ns) / 1e9 * route.speed_mps
    x, y = np.interp(s, route.s, route.x), np.interp(s, route.s, route.y)
    yaw = np.interp(s, route.s, route.yaw_enu)
    dyaw_ds = np.gradient(route.yaw_enu, route.s, edge_order=1)
    yaw_rate = np.interp(s, route.s, dyaw_ds) * route.speed_mps
    enu = np.column_stack([x, y, np.full_like(x, phone.height_m)])
    v = route.speed_mps
    vel = np.column_stack([v * np.cos(yaw), v * np.sin(yaw), np.zeros_like(x)])
    heading = np.pi / 2 - yaw + np.radians(phone.yaw_deg)  # compass: clockwise from north
    mount = rot_x(np.radians(-phone.pitch_down_deg)) @ rot_z(np.radians(phone.roll_deg))
    ned_from_cam = rot_z(heading) @ NED_FROM_CAMERA_NORTH @ mount
    enu_from_cam = NED_FROM_ENU.T @ ned_from_cam
    return Trajectory(t_ns, enu, enu_from_cam, vel, yaw_rate)


def geodetic(world: World, enu: F64) -> F64:
    return geodetic_from_enu(enu, np.array(world.origin_llh))


def ned_local_from_enu_world(world: World, llh: F64) -> F64:
    """(N, 3, 3) rotation world ENU -> local NED at each point (the tangent planes differ by
    distance / Earth radius: 8e-5 rad at 500 m; applied exactly)."""
    o = world.origin_llh
    ecef_from_enu_world = ecef_from_ned_rotation(o[0], o[1]) @ NED_FROM_ENU
    R = ecef_from_ned_rotation(llh[:, 0], llh[:, 1])
    return np.einsum("nji,jk->nik", R, ecef_from_enu_world)


def gnss_rows(world: World, traj: Trajectory, model: GnssModel,
              rng: np.random.Generator) -> dict[str, NDArray[np.generic]]:
    """The phone's GNSS fixes for a 20 Hz truth trajectory: columns of ``gnss.csv``."""
    n = len(traj.t_ns)
    dt_s = np.diff(traj.t_ns, prepend=traj.t_ns[0]) / 1e9
    bias = np.column_stack([_gauss_markov(rng, dt_s, model.bias_h_m, model.bias_tau_s),
                            _gauss_markov(rng, dt_s, model.bias_h_m, model.bias_tau_s),
                            _gauss_markov(rng, dt_s, model.bias_v_m, model.bias_tau_s)])
    noise = rng.normal(0, 1, (n, 3)) * [model.noise_h_m, model.noise_h_m, model.noise_v_m]
    jump = np.zeros((n, 3))
    t_s = (traj.t_ns - traj.t_ns[0]) / 1e9
    n_jumps = rng.poisson(model.jump_rate_per_s * (t_s[-1] if n else 0))
    for _ in range(int(n_jumps)):
        start, dur = rng.uniform(0, t_s[-1]), rng.uniform(*model.jump_s)
        ang, mag = rng.uniform(0, 2 * np.pi), rng.uniform(*model.jump_m)
        on = (t_s >= start) & (t_s < start + dur)
        jump[on, :2] += mag * np.array([np.cos(ang), np.sin(ang)])
    err = bias + noise + jump
    llh = geodetic(world, traj.enu + err)
    sigma_h = np.hypot(model.bias_h_m, model.noise_h_m)
    h_acc = 1.5 * sigma_h + np.linalg.norm(jump[:, :2], axis=1)
    speed = np.linalg.norm(traj.vel, axis=1) + rng.normal(0, 0.2, n)
    bearing = np.degrees(np.arctan2(traj.vel[:, 0], traj.vel[:, 1])) % 360
    return {"t_ns": traj.t_ns, "lat_deg": llh[:, 0], "lon_deg": llh[:, 1], "height_m": llh[:, 2],
            "h_acc_m": np.round(h_acc, 2),
            "v_acc_m": np.full(n, round(1.5 * np.hypot(model.bias_v_m, model.noise_v_m), 2)),
            "speed_mps": np.round(np.abs(speed), 3), "bearing_deg": np.round(bearing, 2),
            "provider": np.array(["GPS"] * n)}


def _gauss_markov(rng: np.random.Generator, dt_s: F64, sigma: float, tau_s: float) -> F64:
    out = np.empty(len(dt_s))
    x = rng.normal(0, sigma)
    for i, d in enumerate(dt_s):
        a = np.exp(-d / tau_s)
        x = a * x + np.sqrt(1 - a * a) * sigma * rng.normal()
        out[i] = x
    return out


def attitude_rows(world: World, traj: Trajectory, phone: Phone, model: AttitudeModel,
                  rng: np.random.Generator) -> tuple[F64, F64, float]:
    """Reported ``ned_from_body`` (N, 3, 3), heading relative to magnetic north, with errors;
    the true ``ned_from_body`` (N, 3, 3); and the declination used (degrees)."""
    llh = geodetic(world, traj.enu)
    ned_from_cam = ned_local_from_enu_world(world, llh) @ traj.enu_from_camera
    b_c = body_from_camera(phone.mount)  # type: ignore[arg-type]
    true_nb: F64 = np.einsum("nij,kj->nik", ned_from_cam, b_c)
    dt_s = np.diff(traj.t_ns, prepend=traj.t_ns[0]) / 1e9
    n = len(dt_s)
    dpsi = _gauss_markov(rng, dt_s, model.heading_bias_deg, model.heading_tau_s)
    tilt = rng.normal(0, model.tilt_bias_deg, 2)
    noise = rng.normal(0, model.noise_deg, (n, 3))
    err = (rot_z(np.radians(dpsi + noise[:, 0])) @ rot_y(np.radians(tilt[0] + noise[:, 1]))
           @ rot_x(np.radians(tilt[1] + noise[:, 2])))
    mid = np.median(llh, axis=0)
    when = dt.datetime.fromtimestamp(int(np.median(traj.t_ns)) / 1e9, tz=dt.UTC).date()
    decl = declination_deg(float(mid[0]), float(mid[1]), float(mid[2]), when)
    reported = true_from_magnetic(decl).T @ err @ true_nb
    return reported, true_nb, decl


def imu_rows(traj: Trajectory, ned_from_body: F64, ned_from_body_mag: F64,
             rng: np.random.Generator) -> dict[str, F64]:
    """Accelerometer (specific force, m/s^2), gyroscope (rad/s), magnetometer (uT), body axes."""
    n = len(traj.t_ns)
    v_ned = traj.vel[:, [1, 0, 2]] * [1, 1, -1]
    t_s = traj.t_ns / 1e9
    a_ned = np.gradient(v_ned, t_s, axis=0) if n > 1 else np.zeros((n, 3))
    f_ned = a_ned - np.array([0.0, 0.0, GRAVITY])
    bT = np.transpose(ned_from_body, (0, 2, 1))
    accel = np.einsum("nij,nj->ni", bT, f_ned) + rng.normal(0, 0.05, (n, 3))
    w_ned = np.column_stack([np.zeros(n), np.zeros(n), -traj.yaw_rate])  # yaw about down
    gyro = np.einsum("nij,nj->ni", bT, w_ned) + rng.normal(0, 0.002, (n, 3))
    mag = np.einsum("nji,j->ni", ned_from_body_mag, FIELD_NED_UT) + rng.normal(0, 0.4, (n, 3))
    return {"accel": accel, "gyro": gyro, "mag": mag}
