"""One simulated session: phone, route, truth trajectory and every sensor stream it records."""

from __future__ import annotations

import uuid
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from hdmap.lab.sim.drive import (
    AttitudeModel,
    GnssModel,
    Phone,
    Route,
    attitude_rows,
    gnss_rows,
    imu_rows,
    make_phone,
    plan_route,
    trajectory,
)
from hdmap.lab.sim.oracle import CameraTruth
from hdmap.lab.sim.render import CONDITIONS, WEATHER, Look
from hdmap.lab.sim.world import World

F64 = NDArray[np.float64]
T0_NS = 1_780_000_000_000_000_000  # 2026-05-28T20:26:40Z, the first session's start
SESSION_GAP_NS = 3_600_000_000_000  # sessions are recorded an hour apart
GNSS_HZ, ATT_HZ, OBD_HZ = 20, 50, 2


@dataclass(frozen=True, slots=True)
class SimOptions:
    sessions: int = 3
    seed: int = 0
    fps: float = 30.0
    duration_s: float = 120.0
    width: int = 640
    height: int = 360
    render: bool = True
    train_every: int = 15  # export every N-th rendered frame to the training set (0: none)
    gnss: GnssModel = field(default_factory=GnssModel)
    attitude: AttitudeModel = field(default_factory=AttitudeModel)
    # harder scenarios (hdmap bench accuracy --scenario); the defaults change nothing
    look: tuple[str, str] | None = None  # (condition, weather) for every session
    style: str = "plain"  # rendering: plain, or varied (hdmap.lab.sim.texture; for training data)
    crooked_every: int = 0  # every N-th session (index % N == N - 1): a crooked mount
    crooked_deg: tuple[float, float] = (6.0, 12.0)  # its extra yaw and roll, either sign
    clock_offset_every: int = 0  # every N-th session: the camera clock runs off
    clock_offset_ms: tuple[float, float] = (200.0, 400.0)  # by this much, either sign


@dataclass(slots=True)
class SimSession:
    session_id: str
    index: int
    t0_ns: int
    phone: Phone
    look: Look
    route: Route
    frames_t_ns: NDArray[np.int64]
    camera: CameraTruth
    gnss: dict[str, NDArray[np.generic]]
    attitude_t_ns: NDArray[np.int64]
    ned_from_body_reported: F64
    imu: dict[str, F64]
    obd_t_ns: NDArray[np.int64] | None
    obd_speed: F64 | None
    declination_deg: float
    # the camera clock's error: frames are rendered at ``frames_t_ns`` (the truth) and
    # stamped ``frames_t_ns + clock_offset_ns`` in the bundle, whose manifest says 0
    clock_offset_ns: int = 0


def _every(n: int, k: int) -> bool:
    return n > 0 and k % n == n - 1


def _scenario(opts: SimOptions, k: int, phone: Phone, look: Look) -> tuple[Phone, Look, int]:
    """The session's phone, look and camera clock offset under ``opts``' harder scenarios,
    drawn from their own stream so the default sessions are unchanged."""
    rng = np.random.default_rng([opts.seed, 3, k])
    if opts.look is not None:
        look = replace(look, condition=opts.look[0], weather=opts.look[1])
    if _every(opts.crooked_every, k):
        yaw, roll = rng.uniform(*opts.crooked_deg, 2) * rng.choice([-1.0, 1.0], 2)
        phone = replace(phone, yaw_deg=round(phone.yaw_deg + float(yaw), 3),
                        roll_deg=round(phone.roll_deg + float(roll), 3))
    offset_ns = 0
    if _every(opts.clock_offset_every, k):
        ms = float(rng.uniform(*opts.clock_offset_ms)) * float(rng.choice([-1.0, 1.0]))
        offset_ns = round(ms * 1e6)
    return phone, look, offset_ns


def make_sessions(world: World, opts: SimOptions) -> list[SimSession]:
    """Deterministic sessions for ``opts`` (routes share coverage bookkeeping)."""
    rng = np.random.default_rng([opts.seed, 1])
    visits: dict[tuple[int, int, int, int], int] = {}
    out = []
    for k in range(opts.sessions):
        srng = np.random.default_rng([opts.seed, 2, k])
        sid = str(uuid.UUID(int=int(rng.integers(0, 2**63)) << 64 | int(rng.integers(0, 2**63)),
                            version=4))
        phone = make_phone(srng, k, opts.width, opts.height)
        look = Look(str(srng.choice(CONDITIONS, p=[0.6, 0.25, 0.15])),
                    str(srng.choice(WEATHER, p=[0.7, 0.15, 0.15])), opts.style)
        phone, look, clock_offset_ns = _scenario(opts, k, phone, look)
        t0 = T0_NS + k * SESSION_GAP_NS
        speed_guess = 11.0
        route = plan_route(world, srng, opts.duration_s * speed_guess + 30, visits)
        dur_ns = int(opts.duration_s * 1e9)
        t_g = t0 + np.arange(0, dur_ns + 1, 1_000_000_000 // GNSS_HZ, dtype=np.int64)
        t_a = t0 + np.arange(0, dur_ns + 1, 1_000_000_000 // ATT_HZ, dtype=np.int64)
        n_frames = int((opts.duration_s - 0.2) * opts.fps)
        t_f = t0 + 100_000_000 + np.round(np.arange(n_frames) * 1e9 / opts.fps).astype(np.int64)
        tr_f = trajectory(route, phone, t0, t_f)
        tr_g = trajectory(route, phone, t0, t_g)
        tr_a = trajectory(route, phone, t0, t_a)
        reported, true_nb, decl = attitude_rows(world, tr_a, phone, opts.attitude, srng)
        imu = imu_rows(tr_a, true_nb, reported, srng)
        obd_t = obd_v = None
        if phone.has_obd:
            obd_t = t0 + np.arange(0, dur_ns + 1, 1_000_000_000 // OBD_HZ, dtype=np.int64)
            obd_v = np.round(route.speed_mps + srng.normal(0, 0.1, len(obd_t)), 2)
        out.append(SimSession(
            sid, k, t0, phone, look, route, t_f,
            CameraTruth(t_f, tr_f.enu, tr_f.enu_from_camera, phone.K(), opts.width, opts.height,
                        clock_offset_ns),
            gnss_rows(world, tr_g, opts.gnss, srng), t_a, reported, imu, obd_t, obd_v, decl,
            clock_offset_ns))
    return out
