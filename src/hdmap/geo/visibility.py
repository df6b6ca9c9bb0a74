"""Which map objects a camera could have seen: inside the image and within a depth range.

Used so that only objects that should have been seen can be counted as missed. Objects and
cameras are put in one local NED frame at the first camera position; over a drive of a few
kilometres the tilt between tangent frames (distance / Earth radius, 1.6e-4 rad per km) moves a
point 80 m away by about 1 cm, far below what decides visibility.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise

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
    # a phone's height is far less certain than its place: boxes grow up and down by
    # fx * height_sigma_m / Z pixels (after the map-aided correction the simulated phones'
    # keyframe heights are off by about 2 m at the 5th and 95th percentiles, 4-5.6 m at the
    # 95th in the worst drives: docs/algorithm.md, "Occlusion and the phone's height")
    height_sigma_m: float = 5.0

    def __post_init__(self) -> None:
        if len(self.frame) > 1 and bool((np.diff(self.frame) < 0).any()):
            raise ValueError("Occluders.frame must be sorted: boxes are looked up by frame")

    def hides(self, frame: NDArray[np.int64], u: F64, v: F64, z: F64) -> NDArray[np.bool_]:
        """For P object-frame pairs (``frame`` (P,) positions in the frame list, pixel ``u``,
        ``v`` and depth ``z`` of the object there), whether a box of that frame hides it."""
        lo = np.searchsorted(self.frame, frame, side="left")
        n = np.searchsorted(self.frame, frame, side="right") - lo
        out = np.zeros(len(frame), dtype=bool)
        if not n.any():
            return out
        pair = np.repeat(np.arange(len(frame)), n)  # one row per (pair, box of its frame)
        start = np.cumsum(n) - n
        box = lo[pair] + np.arange(len(pair)) - start[pair]
        b, d = self.box_xyxy[box], self.depth_m[box]
        zp = np.maximum(z[pair], 1.0)
        pad = self.fx * self.position_sigma_m / zp
        pad_v = self.fx * max(self.height_sigma_m, self.position_sigma_m) / zp
        up, vp = u[pair], v[pair]
        hit = ((up >= b[:, 0] - pad) & (up <= b[:, 2] + pad) & (vp >= b[:, 1] - pad_v)
               & (vp <= b[:, 3] + pad_v) & (d < z[pair] - self.margin_m))
        out[pair[hit]] = True
        return out


@dataclass(frozen=True, slots=True)
class InView:
    """The object-frame pairs where an object is in view, sorted by object, then frame:
    ``obj`` and ``frame`` indices, the camera-frame depth ``z_m`` and the angle off the
    optical axis ``off_axis_rad``."""

    obj: NDArray[np.int64]
    frame: NDArray[np.int64]
    z_m: F64
    off_axis_rad: F64

    def per_object(self, m: int) -> list[slice]:
        """For each of ``m`` objects, the slice of its pairs."""
        bounds = np.searchsorted(self.obj, np.arange(m + 1)).tolist()
        return [slice(a, b) for a, b in pairwise(bounds)]


def in_view(objects_llh: ArrayLike, camera_llh: ArrayLike, ned_from_camera: ArrayLike,
            K: ArrayLike, width: int, height: int, min_depth_m: float = 0.2,
            max_depth_m: float | ArrayLike = 80.0, margin_px: float = 0.0,
            occluders: Occluders | None = None) -> InView:
    """The pairs of (M, 3) objects (llh) and F camera poses ((F, 3) llh, (F, 3, 3)
    ``ned_from_camera``) where the object lies within ``max_depth_m`` horizontally (a number,
    or (M,) one per object), projects inside the image (shrunk by ``margin_px``) with
    camera-frame depth Z in [``min_depth_m``, ``max_depth_m``], and is not hidden by
    ``occluders`` (boxes detected in those frames: an object whose pixel falls inside a box
    whose depth is ``occluders.margin_m`` or more nearer is hidden there). The pairs of
    ``FRAMES_PER_BLOCK`` frames at a time, from one k-d tree query between those cameras and
    the objects, tested together."""
    obj = np.asarray(objects_llh, dtype=np.float64).reshape(-1, 3)
    cams = np.asarray(camera_llh, dtype=np.float64).reshape(-1, 3)
    R = np.asarray(ned_from_camera, dtype=np.float64).reshape(-1, 3, 3)
    k = np.asarray(K, dtype=np.float64)
    reach = np.broadcast_to(np.asarray(max_depth_m, dtype=np.float64), (len(obj),))
    none = np.zeros(0, dtype=np.int64)
    if len(obj) == 0 or len(cams) == 0:
        return InView(none, none, np.zeros(0), np.zeros(0))
    origin = cams[0]
    obj_ned = ned_from_geodetic(obj, origin)
    cam_ned = ned_from_geodetic(cams, origin)
    objects = cKDTree(obj_ned[:, :2])
    found = [_in_view_block(range(a, min(a + FRAMES_PER_BLOCK, len(cams))), objects, obj_ned,
                            cam_ned, R, k, reach, width, height, min_depth_m, margin_px,
                            occluders)
             for a in range(0, len(cams), FRAMES_PER_BLOCK)]
    o, f, z, off = (np.concatenate([b[i] for b in found]) for i in range(4))
    order = np.lexsort((f, o))
    return InView(o[order].astype(np.int64, copy=False), f[order].astype(np.int64, copy=False),
                  z[order].astype(np.float64, copy=False),
                  off[order].astype(np.float64, copy=False))


FRAMES_PER_BLOCK = 2048  # in_view pairs this many frames at a time: memory stays bounded


def _in_view_block(frames: range, objects: cKDTree, obj_ned: F64, cam_ned: F64, R: F64,
                   k: F64, reach: F64, width: int, height: int, min_depth_m: float,
                   margin_px: float, occluders: Occluders | None
                   ) -> tuple[NDArray[np.int64], NDArray[np.int64], F64, F64]:
    """:func:`in_view` for the cameras ``frames``: (object, frame, depth, off-axis angle)."""
    near = cKDTree(cam_ned[frames.start:frames.stop, :2]).sparse_distance_matrix(
        objects, float(reach.max()), output_type="ndarray")
    f = near["i"].astype(np.int64) + frames.start
    o = near["j"].astype(np.int64)
    keep = near["v"] <= reach[o]
    f, o = f[keep], o[keep]
    # camera_from_ned = R.T, applied row-wise: (p - c) @ R
    pc = np.einsum("pi,pij->pj", obj_ned[o] - cam_ned[f], R[f])
    z = pc[:, 2]
    ok = (z >= min_depth_m) & (z <= reach[o])
    zs = np.where(ok, z, 1.0)
    u = k[0, 0] * pc[:, 0] / zs + k[0, 2]
    v = k[1, 1] * pc[:, 1] / zs + k[1, 2]
    ok &= (u >= margin_px) & (u <= width - margin_px) & (v >= margin_px) & (
        v <= height - margin_px)
    if occluders is not None and ok.any():
        ok[ok] = ~occluders.hides(f[ok], u[ok], v[ok], z[ok])
    off = np.arctan2(np.hypot(pc[ok, 0], pc[ok, 1]), z[ok])
    return o[ok], f[ok], z[ok], off


def frames_seeing(objects_llh: ArrayLike, camera_llh: ArrayLike, ned_from_camera: ArrayLike,
                  K: ArrayLike, width: int, height: int, min_depth_m: float = 0.2,
                  max_depth_m: float | ArrayLike = 80.0, margin_px: float = 0.0,
                  occluders: Occluders | None = None) -> NDArray[np.int64]:
    """For (M, 3) objects (llh) and F camera poses, the number of frames in which each
    object is in view (:func:`in_view`, same arguments). (M,) int."""
    m = len(np.asarray(objects_llh, dtype=np.float64).reshape(-1, 3))
    pairs = in_view(objects_llh, camera_llh, ned_from_camera, K, width, height, min_depth_m,
                    max_depth_m, margin_px, occluders)
    return np.bincount(pairs.obj, minlength=m).astype(np.int64)


def visible(objects_llh: ArrayLike, camera_llh: ArrayLike, ned_from_camera: ArrayLike,
            K: ArrayLike, width: int, height: int, min_depth_m: float = 0.2,
            max_depth_m: float = 80.0, min_frames: int = 1) -> NDArray[np.bool_]:
    """(M,) bool: seen by at least ``min_frames`` frames (see :func:`frames_seeing`)."""
    return frames_seeing(objects_llh, camera_llh, ned_from_camera, K, width, height,
                         min_depth_m, max_depth_m) >= min_frames
