"""Which map objects a camera could have seen: inside the image and within a depth range.

Used so that only objects that should have been seen can be counted as missed. Objects and
cameras are put in one local NED frame at the first camera position; over a drive of a few
kilometres the tilt between tangent frames (distance / Earth radius, 1.6e-4 rad per km) moves a
point 80 m away by about 1 cm, far below what decides visibility.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from hdmap.geo.geodesy import ned_from_geodetic

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Occluders:
    """Detections that can hide map objects: ``frame`` (D,) position in the frame list given
    to :func:`frames_seeing`, ``box_xyxy`` (D, 4) pixels, ``depth_m`` (D,) metres."""

    frame: NDArray[np.int64]
    box_xyxy: F64
    depth_m: F64
    margin_m: float = 1.0  # the occluder must be this much nearer
    position_sigma_m: float = 1.5  # pose uncertainty: boxes grow by fx * sigma / Z pixels
    fx: float = 0.0

    def hides(self, f: int, u: F64, v: F64, z: F64) -> NDArray[np.bool_]:
        lo, hi = np.searchsorted(self.frame, [f, f + 1])
        out = np.zeros(len(u), dtype=bool)
        pad = self.fx * self.position_sigma_m / np.maximum(z, 1.0)
        for b, d in zip(self.box_xyxy[lo:hi], self.depth_m[lo:hi], strict=True):
            out |= ((u >= b[0] - pad) & (u <= b[2] + pad) & (v >= b[1] - pad) & (v <= b[3] + pad)
                    & (d < z - self.margin_m))
        return out


def frames_seeing(objects_llh: ArrayLike, camera_llh: ArrayLike, ned_from_camera: ArrayLike,
                  K: ArrayLike, width: int, height: int, min_depth_m: float = 0.2,
                  max_depth_m: float = 80.0, margin_px: float = 0.0,
                  occluders: Occluders | None = None) -> NDArray[np.int64]:
    """For (M, 3) objects (llh) and F camera poses ((F, 3) llh, (F, 3, 3) ``ned_from_camera``),
    the number of frames in which each object projects inside the image (shrunk by
    ``margin_px``) with camera-frame depth Z in [``min_depth_m``, ``max_depth_m``]. (M,) int.

    ``occluders``: boxes detected in those frames (a parked car, say); an object whose pixel
    falls inside a box whose depth is ``occluders.margin_m`` or more nearer is hidden there.
    """
    obj = np.asarray(objects_llh, dtype=np.float64).reshape(-1, 3)
    cams = np.asarray(camera_llh, dtype=np.float64).reshape(-1, 3)
    R = np.asarray(ned_from_camera, dtype=np.float64).reshape(-1, 3, 3)
    k = np.asarray(K, dtype=np.float64)
    counts = np.zeros(len(obj), dtype=np.int64)
    if len(obj) == 0 or len(cams) == 0:
        return counts
    origin = cams[0]
    obj_ned = ned_from_geodetic(obj, origin)
    cam_ned = ned_from_geodetic(cams, origin)
    tree = cKDTree(obj_ned[:, :2])
    for f, near in enumerate(tree.query_ball_point(cam_ned[:, :2], r=max_depth_m)):
        if not near:
            continue
        idx = np.asarray(near, dtype=np.int64)
        pc = (obj_ned[idx] - cam_ned[f]) @ R[f]  # camera_from_ned = R.T, applied row-wise
        z = pc[:, 2]
        ok = (z >= min_depth_m) & (z <= max_depth_m)
        zs = np.where(ok, z, 1.0)
        u = k[0, 0] * pc[:, 0] / zs + k[0, 2]
        v = k[1, 1] * pc[:, 1] / zs + k[1, 2]
        ok &= (u >= margin_px) & (u <= width - margin_px) & (v >= margin_px) & (
            v <= height - margin_px)
        if occluders is not None and ok.any():
            ok &= ~occluders.hides(f, u, v, z)
        counts[idx[ok]] += 1
    return counts


def visible(objects_llh: ArrayLike, camera_llh: ArrayLike, ned_from_camera: ArrayLike,
            K: ArrayLike, width: int, height: int, min_depth_m: float = 0.2,
            max_depth_m: float = 80.0, min_frames: int = 1) -> NDArray[np.bool_]:
    """(M,) bool: seen by at least ``min_frames`` frames (see :func:`frames_seeing`)."""
    return frames_seeing(objects_llh, camera_llh, ned_from_camera, K, width, height,
                         min_depth_m, max_depth_m) >= min_frames
