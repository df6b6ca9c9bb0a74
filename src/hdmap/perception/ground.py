"""Plane ranging, no depth model. Ground-plane ranging: the depth of an object standing on the
road or sidewalk from where its box's bottom edge meets the ground, given the camera's height
and attitude. Height-plane ranging (:func:`height_depth`): the depth of an object that hangs
at a known height above the road (a traffic light head over the street, a footbridge) from
where the ray through its box's centre meets that height.

Frames: camera OpenCV (x right, y down, z forward); ``ned_from_camera`` rotates into local NED
(z down). The ground is the plane ``height_m`` below the camera. The ray through the bottom-centre
pixel is intersected with it; its camera-frame Z is returned (metres; NaN when the ray does not
go down, i.e. the bottom edge is at or above the horizon).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]


def ground_depth(xyxy: NDArray[np.floating], K: F64, ned_from_camera: F64, height_m: float,
                 min_down: float = 1e-3) -> F64:
    """(N, 4) boxes [u0, v0, u1, v1] (undistorted pixels) -> (N,) depth Z in metres."""
    b = np.asarray(xyxy, dtype=np.float64).reshape(-1, 4)
    u = (b[:, 0] + b[:, 2]) / 2
    v = b[:, 3]
    d = np.column_stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(len(b))])
    down = d @ np.asarray(ned_from_camera, dtype=np.float64)[2]  # NED z of each ray
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(down > min_down, height_m / down, np.nan)
    return z


def height_depth(uv: NDArray[np.floating], K: F64, ned_from_camera: F64, above_camera_m: float,
                 min_up: float = 0.02) -> F64:
    """(N, 2) undistorted pixels -> (N,) depth Z in metres where each pixel's ray reaches
    ``above_camera_m`` above the camera (NaN when the ray does not rise by at least
    ``min_up`` per metre of depth: near the horizon a height error is a range error many
    times over)."""
    p = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    d = np.column_stack([(p[:, 0] - K[0, 2]) / K[0, 0], (p[:, 1] - K[1, 2]) / K[1, 1],
                         np.ones(len(p))])
    up = -(d @ np.asarray(ned_from_camera, dtype=np.float64)[2])  # NED z is down
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where((up > min_up) & (above_camera_m > 0), above_camera_m / up, np.nan)
    return np.asarray(z, np.float64)
