"""Map-aided correction of a session's slowly varying GNSS bias and heading error.

Phone positions in a street canyon carry a bias of several metres that drifts over tens of
seconds, and the phone's heading is off by a few degrees; the surveyed map is far better.
Each observation is paired with its nearest same-class map object within ``search_m``. The
horizontal residual (map minus observation, east-north metres) is modelled as

    r = b(t) + eps(t) * J v,      J v = (-v_n, v_e)

where ``b`` is the position bias, ``eps`` a small heading error (radians, counter-clockwise
seen from above) and ``v`` the observation's camera-to-object vector (``view_en_m``). ``b`` and
``eps`` are estimated at each observation's time by weighted least squares with a Gaussian
kernel over recording time, Tukey reweighting (so new or removed objects and wrong pairings
barely count) and a ridge prior on ``eps``; the correction ``b + eps J v`` is added to the
observation. Pure: numpy and scipy, ENU metres, ``t_ns`` in ns.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from hdmap.geo.geodesy import enu_from_geodetic, geodetic_from_enu
from hdmap.mapping.match import MapIndex
from hdmap.mapping.types import MapObject, Observation

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class AlignParams:
    search_m: tuple[float, ...] = (8.0, 3.0)  # pairing radius of each pass (metres)
    bandwidth_s: float = 6.0  # Gaussian kernel over recording time
    tukey_c_m: tuple[float, ...] = (8.0, 5.0, 3.5, 2.5, 2.5)  # Tukey cut-off per iteration:
    # residuals this far from the current estimate get no weight (annealed from wide to tight)
    min_weight: float = 3.0  # kernel weight (pairs) needed for a local estimate
    max_offset_m: float = 15.0
    heading: bool = True  # estimate the heading error too
    heading_prior_rad: float = 0.05  # ridge prior on the heading error (1 sigma)
    residual_sigma_m: float = 0.7  # expected residual after correction (sets the ridge)


@dataclass(frozen=True, slots=True)
class Alignment:
    """What was estimated: per observation east/north offset applied (m); how many pairs
    supported it; at each of the ``query_t_ns`` given, the position bias correction
    ``bias_en_m`` (Q, 2), ``heading_rad`` (Q,) (counter-clockwise seen from above) and
    ``up_m`` (Q,) (the vertical correction, from the heights of the same pairs)."""

    offsets_en_m: F64
    pairs: int
    bias_en_m: F64
    heading_rad: F64
    up_m: F64

    @staticmethod
    def none(n_obs: int, n_query: int) -> Alignment:
        return Alignment(np.zeros((n_obs, 2)), 0, np.zeros((n_query, 2)), np.zeros(n_query),
                         np.zeros(n_query))


def align_session(observations: Sequence[Observation], objects: Sequence[MapObject],
                  params: AlignParams | None = None,
                  query_t_ns: NDArray[np.int64] | None = None,
                  ) -> tuple[list[Observation], Alignment]:
    """Observations corrected for the session's estimated bias and heading error (east-north
    only), and the estimate at ``query_t_ns`` (e.g. keyframe times, to correct poses)."""
    p = params or AlignParams()
    obs = list(observations)
    q_ns = np.empty(0, np.int64) if query_t_ns is None else np.asarray(query_t_ns, np.int64)
    if not obs or not objects:
        return obs, Alignment.none(len(obs), len(q_ns))
    origin = np.array(obs[0].llh)
    index = MapIndex(objects, origin, horizontal=True)
    enu = enu_from_geodetic(np.array([o.llh for o in obs]), origin)
    t_s = (np.array([o.t_ns for o in obs], dtype=np.int64) - obs[0].t_ns) / 1e9
    cls = np.array([o.cls for o in obs])
    view = np.array([o.view_en_m if o.view_en_m is not None else (0.0, 0.0) for o in obs])
    jv = np.column_stack([-view[:, 1], view[:, 0]]) if p.heading else np.zeros_like(view)
    q_s = (q_ns - obs[0].t_ns) / 1e9
    offset = np.zeros((len(obs), 2))
    theta_q = np.zeros((len(q_s), 3))
    pairs = 0
    ok = np.zeros(len(obs), dtype=bool)
    for radius in p.search_m:
        resid, ok_r = _residuals(index, cls, enu[:, :2] + offset, radius)
        if int(ok_r.sum()) < p.min_weight:
            break
        ok, pairs = ok_r, int(ok_r.sum())
        theta = _fit(np.r_[t_s, q_s], resid, jv, ok, t_s, p)
        offset = offset + _apply(theta[:len(t_s)], jv)
        theta_q = theta_q + theta[len(t_s):]
    if not pairs:
        return obs, Alignment.none(len(obs), len(q_s))
    dz = _height_residuals(index, cls, enu, offset, ok, p.search_m[-1])
    up_q = _fit_1d(q_s, t_s[ok], dz, p)
    norm = np.linalg.norm(offset, axis=1, keepdims=True)
    offset = np.where(norm > p.max_offset_m, offset * p.max_offset_m / np.maximum(norm, 1e-9),
                      offset)
    moved = enu.copy()
    moved[:, :2] += offset
    llh = geodetic_from_enu(moved, origin)
    out = [replace(o, llh=(float(a), float(b), float(c))) for o, (a, b, c) in
           zip(obs, llh, strict=True)]
    return out, Alignment(offset, pairs, theta_q[:, :2], theta_q[:, 2], up_q)


def _residuals(index: MapIndex, cls: NDArray[np.str_], en: F64,
               radius: float) -> tuple[F64, NDArray[np.bool_]]:
    resid = np.zeros_like(en)
    ok = np.zeros(len(en), dtype=bool)
    for name, ix in index.by_class.items():
        m = np.flatnonzero(cls == name)
        if len(m) == 0:
            continue
        d, j = ix.tree.query(en[m], k=1, distance_upper_bound=radius)
        hit = np.isfinite(d)
        resid[m[hit]] = ix.enu[j[hit], :2] - en[m[hit]]
        ok[m[hit]] = True
    return resid, ok


def _fit(t_q: F64, resid: F64, jv: F64, ok: NDArray[np.bool_], t_s: F64,
         p: AlignParams) -> F64:
    """Kernel-weighted robust least squares of (b_e, b_n, eps) at each query time (Q, 3)."""
    tt, rr, jj = t_s[ok], resid[ok], jv[ok]
    m = len(tt)
    X = np.zeros((m, 2, 3))
    X[:, 0, 0] = X[:, 1, 1] = 1.0
    X[:, :, 2] = jj
    kern = np.exp(-0.5 * ((t_q[:, None] - tt[None, :]) / p.bandwidth_s) ** 2)  # (Q, M)
    ridge = np.diag([1e-6, 1e-6, (p.residual_sigma_m / p.heading_prior_rad) ** 2])
    theta = np.tile(np.r_[np.median(rr, axis=0), 0.0], (len(t_q), 1))  # (Q, 3)
    xtx = np.einsum("mki,mkj->mij", X, X).reshape(m, 9)
    xtr = np.einsum("mki,mk->mi", X, rr)
    for c in p.tukey_c_m:
        pred = np.einsum("mki,ni->nmk", X, theta)  # (Q, M, 2)
        e = np.linalg.norm(rr[None] - pred, axis=2)
        w = kern * np.where(e < c, (1 - (e / c) ** 2) ** 2, 0.0)
        sw = w.sum(axis=1)
        A = (w @ xtx).reshape(-1, 3, 3) + ridge
        est = np.linalg.solve(A, (w @ xtr)[..., None])[..., 0]
        theta = np.where((sw >= p.min_weight * 0.5)[:, None], est, theta)
    return theta


def _apply(theta: F64, jv: F64) -> F64:
    """Correction b + eps J v for each observation (N, 2)."""
    return theta[:, :2] + theta[:, 2:3] * jv


def _height_residuals(index: MapIndex, cls: NDArray[np.str_], enu: F64, offset: F64,
                      ok: NDArray[np.bool_], radius: float) -> F64:
    """Map height minus observation height of the paired observations (``ok``), metres."""
    en = enu[:, :2] + offset
    dz = np.zeros(len(enu))
    for name, ix in index.by_class.items():
        m = np.flatnonzero((cls == name) & ok)
        if len(m):
            _d, j = ix.tree.query(en[m], k=1)
            dz[m] = ix.enu[j, 2] - enu[m, 2]
    return dz[ok]


def _fit_1d(t_q: F64, t: F64, y: F64, p: AlignParams) -> F64:
    """Kernel-weighted Tukey mean of ``y`` at each query time (0 where nothing is near)."""
    if len(y) == 0 or len(t_q) == 0:
        return np.zeros(len(t_q))
    kern = np.exp(-0.5 * ((t_q[:, None] - t[None, :]) / p.bandwidth_s) ** 2)
    est = np.full(len(t_q), float(np.median(y)))
    for c in p.tukey_c_m:
        e = np.abs(y[None, :] - est[:, None])
        w = kern * np.where(e < c, (1 - (e / c) ** 2) ** 2, 0.0)
        sw = w.sum(axis=1)
        est = np.where(sw >= p.min_weight * 0.5, (w @ y) / np.maximum(sw, 1e-12), est)
    return est
