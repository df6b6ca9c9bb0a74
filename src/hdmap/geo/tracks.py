"""Interpolating GNSS and attitude tracks at frame times (the time alignment).

Positions are interpolated linearly in a local ENU frame in metres (never in degrees);
attitude by spherical linear interpolation (slerp). A query time is usable only when both
neighbouring samples exist and are at most ``max_gap_ns`` apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from hdmap.geo.geodesy import enu_from_geodetic, geodetic_from_enu

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

REASON_OK = ""
REASON_BEFORE = "before_track"
REASON_AFTER = "after_track"
REASON_GAP = "track_gap"


@dataclass(frozen=True, slots=True)
class Sampled:
    """Values at query times, with per-query usability and the reason when unusable."""

    values: F64
    usable: NDArray[np.bool_]
    reason: NDArray[np.str_]


def _bracket(t_ns: I64, query_ns: I64, max_gap_ns: int) -> tuple[I64, NDArray[np.str_]]:
    """Index of the sample at or before each query, and why a query cannot be served."""
    idx = np.searchsorted(t_ns, query_ns, side="right") - 1
    reason = np.full(query_ns.shape, REASON_OK, dtype="<U16")
    reason[query_ns < t_ns[0]] = REASON_BEFORE
    reason[query_ns > t_ns[-1]] = REASON_AFTER
    lo = np.clip(idx, 0, len(t_ns) - 1)
    hi = np.clip(idx + 1, 0, len(t_ns) - 1)
    gap = (t_ns[hi] - t_ns[lo]) > max_gap_ns
    exact = query_ns == t_ns[lo]
    reason[(reason == REASON_OK) & gap & ~exact] = REASON_GAP
    return lo, reason


def interpolate_positions(t_ns: I64, llh: F64, query_ns: I64, max_gap_ns: int) -> Sampled:
    """GNSS positions (M, 3) llh at times ``t_ns`` (sorted) -> (N, 3) llh at ``query_ns``.

    Interpolates east, north and up in metres in the ENU frame at the first fix.
    """
    if len(t_ns) < 2:
        n = len(query_ns)
        return Sampled(np.full((n, 3), np.nan), np.zeros(n, bool),
                       np.full(n, "no_track", dtype="<U16"))
    origin = llh[0]
    enu = enu_from_geodetic(llh, origin)
    tq = (query_ns - t_ns[0]).astype(np.float64)
    ts = (t_ns - t_ns[0]).astype(np.float64)
    out_enu = np.column_stack([np.interp(tq, ts, enu[:, k]) for k in range(3)])
    _, reason = _bracket(t_ns, query_ns, max_gap_ns)
    values = geodetic_from_enu(out_enu, origin)
    return Sampled(values, reason == REASON_OK, reason)


def slerp_rotations(t_ns: I64, R: F64, query_ns: I64, max_gap_ns: int) -> Sampled:
    """Rotations (M, 3, 3) at sorted ``t_ns`` -> (N, 3, 3) by slerp at ``query_ns``."""
    n = len(query_ns)
    if len(t_ns) == 0:
        return Sampled(np.full((n, 3, 3), np.nan), np.zeros(n, bool),
                       np.full(n, "no_track", dtype="<U16"))
    if len(t_ns) == 1:
        exact = query_ns == t_ns[0]
        reason = np.where(exact, REASON_OK, "no_track").astype("<U16")
        return Sampled(np.repeat(R[:1], n, axis=0), exact, reason)
    _, reason = _bracket(t_ns, query_ns, max_gap_ns)
    ts = (t_ns - t_ns[0]).astype(np.float64) / 1e9
    tq = np.clip((query_ns - t_ns[0]).astype(np.float64) / 1e9, ts[0], ts[-1])
    slerp = Slerp(ts, Rotation.from_matrix(R))
    return Sampled(slerp(tq).as_matrix(), reason == REASON_OK, reason)
