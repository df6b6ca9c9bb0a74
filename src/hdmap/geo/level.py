"""Levelling the phone's attitude with its accelerometer: a tilt error of the reported
attitude (half a degree is common: the phone's own fusion filter takes the car's
accelerations for tilt) moves every ground-ranged object by metres at 20-40 m, because
ground-plane ranging at range r through a camera h metres up shifts by about r**2 / h per
radian of pitch.

Over a window of time the mean specific force the accelerometer measures, rotated into NED by
the reported attitude, must equal the car's mean acceleration minus gravity; the car's mean
acceleration over the window is its change of velocity (from GNSS) over the window's length,
which GNSS gives far better than any instantaneous acceleration. If the reported attitude is
off by a small rotation ``E`` (NED frame, ``R_reported = E @ R_true``),

    mean(R_reported f_body) = E (dv / T - g)   with g = (0, 0, 9.81) NED,

and to first order ``E v = v + theta x v``: with ``v ~ (aN, aE, -g)`` the north and east
residuals give ``theta_E = -r_N / g`` and ``theta_N = r_E / g`` (heading, ``theta_D``, is not
observable from gravity and is left alone). Frames: NED, rotations ``ned_from_body``.

The reported attitude also jitters from sample to sample (a few tenths of a degree: as much
again at range). :func:`gyro_smoothed` keeps the gyroscope's motion (turns, bumps) and averages
the rest: ``D = R_reported Q^T``, with ``Q`` the gyro's integrated rotation, changes only as
slowly as the reported attitude's errors and the gyro's drift do, so a centred moving mean of
``D`` over ``smooth_s`` (projected back onto rotations) times ``Q`` is the attitude without
the jitter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
GRAVITY_MPS2 = 9.80665


@dataclass(frozen=True, slots=True)
class LevelOptions:
    window_s: float = 30.0  # one tilt estimate per window (windows overlap by half)
    velocity_span_s: float = 1.5  # a window's ends need GNSS fixes this close on both sides
    max_tilt_deg: float = 5.0  # a larger estimate means the inputs disagree: no correction
    max_gravity_error: float = 0.05  # |mean specific force| / g must be within 1 +- this
    smooth_s: float = 1.0  # gyro-aided smoothing window of the attitude (0: none)


@dataclass(frozen=True, slots=True)
class Tilt:
    """Tilt error estimates: window centre times (ns) and (N, 2) north / east rotation
    angles in radians (``R_reported = E(theta) @ R_true``)."""

    t_ns: I64
    theta_ne_rad: F64

    def at(self, t_ns: I64) -> F64:
        """(N, 2) tilt at ``t_ns``, linear between window centres, constant beyond."""
        if len(self.t_ns) == 1:
            return np.repeat(self.theta_ne_rad, len(t_ns), axis=0)
        t = np.asarray(t_ns, dtype=np.float64)
        c = self.t_ns.astype(np.float64)
        return np.column_stack([np.interp(t, c, self.theta_ne_rad[:, k]) for k in range(2)])


def estimate_tilt(accel_t_ns: I64, accel_body: F64, ned_from_body_at_accel: F64,
                  gnss_t_ns: I64, velocity_ned: F64,
                  options: LevelOptions | None = None) -> Tilt | None:
    """The reported attitude's tilt error, per window, from the accelerometer (with gravity,
    m/s^2, body frame), the reported attitude at the accelerometer's times and GNSS
    velocities (NED m/s). ``None`` when no window can be judged (too short, no velocity,
    or inputs that disagree)."""
    o = options or LevelOptions()
    t = np.asarray(accel_t_ns, dtype=np.int64)
    if len(t) < 10 or len(gnss_t_ns) < 2:
        return None
    m = np.einsum("nij,nj->ni", ned_from_body_at_accel, accel_body)
    good: NDArray[np.bool_] = np.asarray(np.isfinite(m).all(axis=1), dtype=bool)
    vgood: NDArray[np.bool_] = np.asarray(np.isfinite(velocity_ned).all(axis=1), dtype=bool)
    span = int(o.velocity_span_s * 1e9)
    win = int(o.window_s * 1e9)
    if not good.any():
        return None
    # a window's ends lie inside both streams
    g = np.asarray(gnss_t_ns, dtype=np.int64)[vgood]
    if not len(g):
        return None
    t0 = max(int(t[good].min()), int(g.min())) + span
    t1 = min(int(t[good].max()), int(g.max())) - span
    if t1 - t0 < 2 * span:
        return None
    starts = [t0] if t1 - t0 <= win else list(range(t0, t1 - win + 1, win // 2))
    if t1 - t0 > win and starts[-1] + win < t1:
        starts.append(t1 - win)
    centres, thetas = [], []
    for a in starts:
        b = min(a + win, t1)
        inside = good & (t >= a) & (t <= b)
        va = _velocity_at(gnss_t_ns, velocity_ned, vgood, a, span)
        vb = _velocity_at(gnss_t_ns, velocity_ned, vgood, b, span)
        if inside.sum() < 10 or va is None or vb is None:
            continue
        f = (vb - va) / ((b - a) / 1e9) - np.array([0.0, 0.0, GRAVITY_MPS2])
        mm = m[inside].mean(axis=0)
        if abs(np.linalg.norm(mm) / GRAVITY_MPS2 - 1) > o.max_gravity_error:
            continue  # not an accelerometer with gravity in m/s^2 (or a bad stretch)
        r = mm - f
        theta = np.array([r[1], -r[0]]) / GRAVITY_MPS2
        if np.degrees(np.abs(theta)).max() > o.max_tilt_deg:
            continue
        centres.append((a + b) // 2)
        thetas.append(theta)
    if not centres:
        return None
    return Tilt(np.array(centres, dtype=np.int64), np.array(thetas, dtype=np.float64))


def levelled(ned_from_x: F64, theta_ne_rad: F64) -> F64:
    """(N, 3, 3) rotations with the tilt error removed: ``E(theta)^T @ R``."""
    th = np.column_stack([theta_ne_rad, np.zeros(len(theta_ne_rad))])
    return np.einsum("nji,njk->nik", _rodrigues(th), ned_from_x)


def gnss_velocity_ned(t_ns: I64, lat_deg: F64, lon_deg: F64, speed_mps: F64,
                      bearing_deg: F64) -> F64:
    """(N, 3) NED velocity: from speed and bearing where both are given, else from the
    positions' differences (central; local flat Earth), with no vertical part."""
    b = np.radians(bearing_deg)
    v = np.column_stack([speed_mps * np.cos(b), speed_mps * np.sin(b), np.zeros(len(t_ns))])
    missing = ~np.isfinite(v).all(axis=1)
    if missing.any() and len(t_ns) >= 2:
        ts = np.asarray(t_ns, dtype=np.float64) / 1e9
        north = np.radians(lat_deg) * 6_371_000.0
        east = np.radians(lon_deg) * 6_371_000.0 * np.cos(np.radians(np.nanmedian(lat_deg)))
        vd = np.column_stack([np.gradient(north, ts), np.gradient(east, ts),
                              np.zeros(len(ts))])
        v[missing] = vd[missing]
    return v


def _velocity_at(t_ns: I64, v: F64, ok: NDArray[np.bool_], at: int,
                 span: int) -> F64 | None:
    """GNSS velocity at ``at``, linear between the fixes about it (None when no fix lies
    within ``span`` on either side). Not a mean over the span: in a turn that is off by
    metres a second."""
    t = np.asarray(t_ns, dtype=np.int64)[ok]
    if not len(t):
        return None
    i = int(np.searchsorted(t, at))
    if i == 0 or i == len(t) or t[i] - at > span or at - t[i - 1] > span:
        if i < len(t) and t[i] == at:
            return np.asarray(v[ok][i], np.float64)
        return None
    w = (at - t[i - 1]) / max(int(t[i] - t[i - 1]), 1)
    vv = v[ok]
    return np.asarray((1 - w) * vv[i - 1] + w * vv[i], np.float64)


def _rodrigues(rotvec: F64) -> F64:
    angle = np.linalg.norm(rotvec, axis=1)
    k = rotvec / np.maximum(angle, 1e-300)[:, None]
    kx = np.zeros((len(rotvec), 3, 3))
    kx[:, 0, 1], kx[:, 0, 2], kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    kx[:, 1, 0], kx[:, 2, 0], kx[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3)[None] + s * kx + (1 - c) * (kx @ kx)


def gyro_smoothed(att_t_ns: I64, ned_from_body: F64, gyro_t_ns: I64, gyro_body: F64,
                  smooth_s: float) -> F64 | None:
    """(N, 3, 3) attitude at ``att_t_ns`` (sorted) with its sample-to-sample jitter averaged
    out over a centred ``smooth_s`` window and the gyroscope's (rad/s, body frame, sorted
    times) motion kept; None when the gyro does not cover the attitude's times."""
    if smooth_s <= 0 or len(gyro_t_ns) < 2 or len(att_t_ns) < 3:
        return None
    ok = np.isfinite(gyro_body).all(axis=1)
    gt, w = np.asarray(gyro_t_ns, dtype=np.int64)[ok], np.asarray(gyro_body)[ok]
    if len(gt) < 2 or gt[0] > att_t_ns[0] + 1e9 or gt[-1] < att_t_ns[-1] - 1e9:
        return None
    from hdmap.geo.tracks import slerp_rotations

    q = _integrate(gt, w)
    Q = slerp_rotations(gt, q, np.asarray(att_t_ns, dtype=np.int64), 10**9).values
    if not np.isfinite(Q).all():
        return None
    D = np.einsum("nij,nkj->nik", ned_from_body, Q)  # R Q^T
    c = np.concatenate([np.zeros((1, 9)), np.cumsum(D.reshape(-1, 9), axis=0)])
    half = int(smooth_s * 1e9 / 2)
    lo = np.searchsorted(att_t_ns, att_t_ns - half, side="left")
    hi = np.searchsorted(att_t_ns, att_t_ns + half, side="right")
    mean = ((c[hi] - c[lo]) / (hi - lo)[:, None]).reshape(-1, 3, 3)
    u, _, vt = np.linalg.svd(mean)
    d = np.sign(np.linalg.det(u @ vt))
    u[:, :, 2] *= d[:, None]  # a rotation, not a reflection
    return np.asarray(np.einsum("nij,njk->nik", u @ vt, Q), np.float64)


def _integrate(t_ns: I64, w: F64) -> F64:
    """(N, 3, 3) body rotation since the first sample: ``Q_k = Q_{k-1} exp([w dt])``
    (trapezoidal rate between samples)."""
    dt = np.diff(t_ns).astype(np.float64) / 1e9
    step = _rodrigues((w[1:] + w[:-1]) / 2 * dt[:, None])
    out = np.empty((len(t_ns), 3, 3))
    q = np.eye(3)
    out[0] = q
    for k in range(len(step)):
        q = q @ step[k]
        out[k + 1] = q
    return out
