"""Headings from a track, and the attitude of a forward, level camera.

An imported bundle's body frame is the camera frame (OpenCV: x right, y down, z forward;
``camera.mount`` is ``matrix`` with ``body_from_camera`` the identity). A camera looking
along heading ``h`` (clockwise from true north), level, has ``ned_from_camera`` columns
x = (-sin h, cos h, 0) (right), y = (0, 0, 1) (down), z = (cos h, sin h, 0) (forward).
"""

from __future__ import annotations

import numpy as np
from pyproj import Geod

from hdmap.bundle.model import F64
from hdmap.geo.rotations import quat_from_matrix

WGS84 = Geod(ellps="WGS84")
#: below this distance between neighbours a bearing is noise (a standing camera)
MIN_BASELINE_M = 0.5


def track_heading_deg(lat_deg: F64, lon_deg: F64) -> F64:
    """Direction of travel at each fix: the geodesic azimuth from the previous fix to the next
    (the first and last use their one neighbour), 0..360 degrees. Where those neighbours are
    closer than :data:`MIN_BASELINE_M` (a fast GNSS at walking speed: GoPro's GPS5 at 18 Hz
    moves 7 cm a sample at 1.2 m/s) the neighbours are taken farther out, to the nearest
    fixes at least half the baseline along the path on either side; NaN where even those are
    closer than the baseline (a standing camera) or there is only one fix."""
    n = len(lat_deg)
    out = np.full(n, np.nan)
    if n < 2:
        return out
    idx = np.arange(n)
    _, _, step = WGS84.inv(lon_deg[:-1], lat_deg[:-1], lon_deg[1:], lat_deg[1:])
    along = np.concatenate([[0.0], np.cumsum(np.nan_to_num(np.asarray(step, np.float64)))])
    half = MIN_BASELINE_M / 2.0
    back = np.searchsorted(along, along - half, side="right") - 1
    ahead = np.searchsorted(along, along + half, side="left")
    lo = np.clip(np.minimum(idx - 1, back), 0, n - 1)
    hi = np.clip(np.maximum(idx + 1, ahead), 0, n - 1)
    az, _, dist = WGS84.inv(lon_deg[lo], lat_deg[lo], lon_deg[hi], lat_deg[hi])
    az = np.mod(np.asarray(az, dtype=np.float64), 360.0)
    ok = np.asarray(dist) >= MIN_BASELINE_M
    out[ok] = az[ok]
    return fill_nan_nearest(out)


def fill_nan_nearest(values: F64) -> F64:
    """NaNs replaced by the nearest finite value (all NaN stays NaN)."""
    ok = np.flatnonzero(np.isfinite(values))
    if not ok.size:
        return values
    idx = np.arange(len(values))
    nearest = ok[np.clip(np.searchsorted(ok, idx), 0, ok.size - 1)]
    before = ok[np.clip(np.searchsorted(ok, idx) - 1, 0, ok.size - 1)]
    pick = np.where(np.abs(before - idx) <= np.abs(nearest - idx), before, nearest)
    return values[pick]


def ned_from_camera_level(heading_deg: F64) -> F64:
    """(N, 3, 3) rotations of a level camera looking along ``heading_deg``."""
    h = np.radians(np.asarray(heading_deg, dtype=np.float64))
    s, c, z = np.sin(h), np.cos(h), np.zeros_like(h)
    right = np.stack([-s, c, z], axis=-1)
    down = np.stack([z, z, np.ones_like(h)], axis=-1)
    forward = np.stack([c, s, z], axis=-1)
    return np.stack([right, down, forward], axis=-1)


def level_quaternions(heading_deg: F64) -> F64:
    """(N, 4) w, x, y, z of :func:`ned_from_camera_level` (``quat_ned_from_body``)."""
    return np.asarray(quat_from_matrix(ned_from_camera_level(heading_deg)), dtype=np.float64)
