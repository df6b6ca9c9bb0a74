"""Oracle perception: detections and depths from the simulator's ground truth, without
rendering pixels, so geometry and matching can be measured apart from model errors.

For each frame and each landmark in front of the camera within range, the box is the
projection of the landmark's 3D box (clipped to the image); the depth is the camera-frame Z
of the surface point that the ray through the box centre hits (the centre of the landmark's
box when that ray misses it); occlusion by buildings and other landmarks is ray cast at nine
points of the box. Optional noise: missed detections, pixel jitter, multiplicative depth
error, false positives.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hdmap.bundle.model import Session
from hdmap.lab.sim.raycast import own_and_nearest_other, pixel_rays, project_boxes
from hdmap.lab.sim.world import World
from hdmap.mapping.types import CLASSES
from hdmap.ports import Detections, FramePoses

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class OracleNoise:
    p_detect: float = 0.9
    pixel_sigma: float = 1.5
    depth_rel_sigma: float = 0.04
    false_positives_per_frame: float = 0.01
    min_visible: float = 0.5  # fraction of the box unoccluded and inside the image
    min_box_px: float = 2.0  # the box's short side ...
    min_box_long_px: float = 10.0  # ... and its long side, at least
    max_depth_m: float = 80.0

    @staticmethod
    def none() -> OracleNoise:
        return OracleNoise(1.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class CameraTruth:
    """A session's true camera: per frame ``t_ns`` (true time), world-ENU position and
    ``enu_from_camera``; intrinsics ``K`` and image size; ``clock_offset_ns``, the error of
    the phone's camera clock (a frame taken at ``t_ns`` is stamped ``t_ns + offset``)."""

    t_ns: NDArray[np.int64]
    enu: F64
    enu_from_camera: F64
    K: F64
    width: int
    height: int
    clock_offset_ns: int = 0


@dataclass(frozen=True, slots=True)
class TruthBox:
    index: int  # into World.after
    box_xyxy: tuple[float, float, float, float]
    depth_m: float
    visible: float


class OraclePerception:
    """Implements :class:`hdmap.ports.Perception` for simulated sessions."""

    name = "oracle"

    def __init__(self, world: World, cameras: dict[str, CameraTruth],
                 noise: OracleNoise | None = None, seed: int = 0) -> None:
        self.world, self.cameras, self.seed = world, cameras, seed
        self.noise = noise or OracleNoise()
        after = world.after
        self.centre = np.array([lm.box.centre for lm in after], dtype=np.float64)
        self.half = np.array([lm.box.half for lm in after], dtype=np.float64)
        bl = [np.array(b.centre) - b.half for b in world.buildings]
        bh = [np.array(b.centre) + b.half for b in world.buildings]
        self.occ_lo = np.vstack([np.array(bl), self.centre - self.half])
        self.occ_hi = np.vstack([np.array(bh), self.centre + self.half])
        self.n_buildings = len(world.buildings)
        self.cls = np.array([lm.cls for lm in after])

    def truth_boxes(self, cam: CameraTruth, f: int) -> list[TruthBox]:
        """Every landmark the camera sees in frame ``f``, noise-free."""
        c, R, K = cam.enu[f], cam.enu_from_camera[f], cam.K
        rel = (self.centre - c) @ R
        near = np.flatnonzero((rel[:, 2] > 0.3) & (rel[:, 2] < self.noise.max_depth_m))
        if len(near) == 0:
            return []
        boxes, ok = project_boxes(self.centre[near], self.half[near], c, R, K)
        clip = np.column_stack([np.maximum(boxes[:, 0], 0.0), np.maximum(boxes[:, 1], 0.0),
                                np.minimum(boxes[:, 2], cam.width - 1.0),
                                np.minimum(boxes[:, 3], cam.height - 1.0)])
        w, h = clip[:, 2] - clip[:, 0], clip[:, 3] - clip[:, 1]
        keep = ok & (np.minimum(w, h) >= self.noise.min_box_px) & (
            np.maximum(w, h) >= self.noise.min_box_long_px)
        if not keep.any():
            return []
        near, boxes, clip, w, h = near[keep], boxes[keep], clip[keep], w[keep], h[keep]
        inside = w * h / np.maximum((boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]),
                                    1e-9)
        vis, depth = self._visibility(near, clip, c, R, K)
        frac = inside * vis
        good = (frac >= self.noise.min_visible) & np.isfinite(depth)
        return [TruthBox(int(i), (float(b[0]), float(b[1]), float(b[2]), float(b[3])),
                         float(d), float(v))
                for i, b, d, v in zip(near[good], clip[good], depth[good], frac[good],
                                      strict=True)]

    def _visibility(self, idx: NDArray[np.int64], box: F64, c: F64, R: F64,
                    K: F64) -> tuple[F64, F64]:
        """Per landmark: unoccluded fraction of 9 rays through its box that hit it, and the
        depth Z where the ray through the box centre hits it."""
        fr = np.array([0.5, 0.2, 0.8])
        a, b = np.meshgrid(fr, fr)  # first ray: the centre
        a, b = a.ravel(), b.ravel()
        uv = np.stack([box[:, None, 0] + a * (box[:, None, 2] - box[:, None, 0]),
                       box[:, None, 1] + b * (box[:, None, 3] - box[:, None, 1])], -1)
        n = len(idx)
        dirs = pixel_rays(uv.reshape(-1, 2), K, R)
        col = np.repeat(self.n_buildings + idx, 9)
        own, other = own_and_nearest_other(c, dirs, self.occ_lo, self.occ_hi, col)
        own, other = own.reshape(n, 9), other.reshape(n, 9)
        hits = np.isfinite(own)
        clear = hits & (own <= other)
        vis = clear.sum(1) / np.maximum(hits.sum(1), 1)
        centre_z = (self.centre[idx] - c) @ R[:, 2]
        depth = np.where(hits[:, 0], own[:, 0], np.where(hits.any(1), centre_z, np.nan))
        return vis, depth

    def detect(self, session: Session, frames: NDArray[np.int64], *,
               poses: FramePoses | None = None,
               progress: Callable[[int, int], None] | None = None) -> Detections:
        cam = self.cameras.get(session.session_id)
        if cam is None:
            raise KeyError(f"the oracle has no ground truth for session {session.session_id}")
        rng = np.random.default_rng([self.seed, zlib.crc32(session.session_id.encode())])
        nz = self.noise
        rows: list[tuple[int, str, float, float, float, float, float, float]] = []
        frames = np.asarray(frames, dtype=np.int64)
        if session.frames is None:
            raise ValueError("the session has no frames")
        t = session.frames.t_ns[frames] - cam.clock_offset_ns  # the true times
        cf = np.clip(np.searchsorted(cam.t_ns, t), 0, max(len(cam.t_ns) - 1, 0))
        if len(t) and not np.array_equal(cam.t_ns[cf], t):
            raise ValueError("frame times differ from the simulator's truth for "
                             f"session {session.session_id}")
        for f, c in zip(frames, cf, strict=True):
            for tb in self.truth_boxes(cam, int(c)):
                if rng.random() > nz.p_detect:
                    continue
                du, dv = rng.normal(0, nz.pixel_sigma, 2) if nz.pixel_sigma else (0.0, 0.0)
                u0, v0, u1, v1 = tb.box_xyxy
                depth = tb.depth_m * float(np.exp(rng.normal(0, nz.depth_rel_sigma)))
                conf = float(rng.uniform(0.5, 0.99))
                rows.append((int(f), str(self.cls[tb.index]), conf, u0 + du, v0 + dv, u1 + du,
                             v1 + dv, depth))
            for _ in range(int(rng.poisson(nz.false_positives_per_frame))):
                u, v = rng.uniform(0, cam.width), rng.uniform(0, cam.height)
                cls = str(CLASSES[int(rng.integers(len(CLASSES)))])
                rows.append((int(f), cls, float(rng.uniform(0.3, 0.7)), u - 8, v - 8, u + 8,
                             v + 8, float(rng.uniform(2, 60))))
        if not rows:
            return Detections.empty()
        cols = list(zip(*rows, strict=True))
        return Detections(np.array(cols[0], np.int64), np.array(cols[1]),
                          np.array(cols[2], float), np.column_stack(cols[3:7]).astype(float),
                          np.array(cols[7], float), {"perception": self.name})
