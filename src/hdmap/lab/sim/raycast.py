"""Exact geometry of boxes seen by a pinhole camera: rays, first hits, projected boxes.

Camera frame is OpenCV (x right, y down, z forward, metres); the world is the simulator's ENU
frame (metres). ``enu_from_camera`` (3, 3) rotates camera vectors into ENU; pixel (u, v) has
the viewing direction ((u - cx) / fx, (v - cy) / fy, 1) in the camera frame, so the ray
parameter of a hit along that direction *is* its camera-frame depth Z.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

F64 = NDArray[np.float64]


def ray_box_t(origin: F64, dirs: F64, lo: F64, hi: F64) -> F64:
    """Entry parameter t >= 0 of rays ``origin + t * dirs`` ((R, 3) dirs) into boxes
    ((B, 3) ``lo``/``hi``): (R, B) array, ``inf`` where the ray misses."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dirs[:, None, :]
        t1 = (lo[None] - origin) * inv
        t2 = (hi[None] - origin) * inv
    tmin = np.nanmax(np.minimum(t1, t2), axis=2)
    tmax = np.nanmin(np.maximum(t1, t2), axis=2)
    hit = (tmax >= np.maximum(tmin, 0.0))
    return np.where(hit, np.maximum(tmin, 0.0), np.inf)


@njit(cache=True, nogil=True)
def own_and_nearest_other(origin: F64, dirs: F64, lo: F64, hi: F64,
                          own: NDArray[np.int64]) -> tuple[F64, F64]:  # pragma: no cover
    """For each ray r: entry t into box ``own[r]`` and the nearest entry t into any other box
    (``inf`` when none); the compiled form of :func:`ray_box_t` for occlusion tests."""
    n, m = dirs.shape[0], lo.shape[0]
    t_own = np.full(n, np.inf)
    t_other = np.full(n, np.inf)
    for r in range(n):
        for b in range(m):
            tmin, tmax = 0.0, np.inf
            for k in range(3):
                d = dirs[r, k]
                if d == 0.0:
                    if origin[k] < lo[b, k] or origin[k] > hi[b, k]:
                        tmin, tmax = 1.0, 0.0
                        break
                    continue
                t1 = (lo[b, k] - origin[k]) / d
                t2 = (hi[b, k] - origin[k]) / d
                if t1 > t2:
                    t1, t2 = t2, t1
                tmin = max(tmin, t1)
                tmax = min(tmax, t2)
            if tmax < tmin:
                continue
            if b == own[r]:
                t_own[r] = tmin
            elif tmin < t_other[r]:
                t_other[r] = tmin
    return t_own, t_other


def pixel_rays(uv: F64, K: F64, enu_from_camera: F64) -> F64:
    """(R, 2) pixels -> (R, 3) ENU directions whose camera-frame z component is 1."""
    d = np.column_stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1],
                         np.ones(len(uv))])
    return d @ enu_from_camera.T


def box_corners(centre: F64, half: F64) -> F64:
    """(B, 3) centres and half-sizes -> (B, 8, 3) corners."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
                     dtype=np.float64)
    return centre[:, None, :] + signs[None] * half[:, None, :]


def project_boxes(centre: F64, half: F64, cam_enu: F64, enu_from_camera: F64, K: F64,
                  near_m: float = 0.3) -> tuple[F64, NDArray[np.bool_]]:
    """Image boxes (B, 4) [u0, v0, u1, v1] of boxes seen from one camera, unclipped, and
    whether every corner lies in front of ``near_m`` (otherwise the box is not usable)."""
    cam = (box_corners(centre, half) - cam_enu) @ enu_from_camera  # camera = R^T (p - c)
    z = cam[..., 2]
    ok: NDArray[np.bool_] = np.asarray((z > near_m).all(axis=1))
    zs = np.where(z > near_m, z, 1.0)
    u = K[0, 0] * cam[..., 0] / zs + K[0, 2]
    v = K[1, 1] * cam[..., 1] / zs + K[1, 2]
    return np.column_stack([u.min(1), v.min(1), u.max(1), v.max(1)]), ok
