"""The ONNX models as the pipeline's :class:`hdmap.ports.Perception`: decode the keyframes,
detect, then range each box: learned depth at the box centre (median window or centre pixel),
or ground-plane ranging for the classes that stand on the ground (selectable)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from hdmap.bundle.images import iter_frames
from hdmap.bundle.model import Session
from hdmap.errors import BundleError, Problem
from hdmap.geo.projection import undistort_pixels
from hdmap.perception.depth import DepthModel, depth_at_boxes
from hdmap.perception.detector import Boxes, Detector
from hdmap.perception.ensemble import DetectorSet
from hdmap.perception.ground import ground_depth, height_depth
from hdmap.perception.manifest import load_manifest
from hdmap.perception.runtime import available_providers
from hdmap.perception.upright import (
    boxes_to_real,
    level_affine,
    level_camera,
    level_roll,
    warp_level,
)
from hdmap.ports import FULLY_DETECTED, Detections, FramePoses

GROUND_CLASSES = frozenset({"traffic_light_pole", "hydrant", "cone", "post", "bus_stop_sign",
                            "barrier", "dynamic_obstacle", "manhole",
                            "pavement_marking_white_solid", "landmark"})


@dataclass(frozen=True, slots=True)
class RangingOptions:
    window: int = 5  # median window at the box centre (pixels); 1 = the paper's centre pixel
    mode: str = "median"  # or "center"
    # ranged where the box meets the ground (hdmap eval models: 2.5 % median error there
    # against 40 % for the small depth model at thin objects); the rest by learned depth
    ground_classes: frozenset[str] = GROUND_CLASSES
    default_height_m: float = 1.4  # camera height when the manifest gives none
    # classes that hang at a known height above the road (m; their box centre): ranged where
    # the ray through the box centre reaches that height (hdmap.perception.ground.
    # height_depth), the learned depth where the ray is too flat. Overhead signal heads are
    # mounted 4.6-5.5 m up in most countries (the simulator's at 5.1 m); set per region.
    height_classes: tuple[tuple[str, float], ...] = (("traffic_light", 5.0),
                                                     ("pedestrian_bridge", 6.5))
    # a frame whose camera is rolled more than this (degrees) is turned level before
    # detection (hdmap.perception.upright; pinhole cameras only); None: never
    upright_min_roll_deg: float | None = 3.0


class OnnxPerception:
    name = "onnx"

    def __init__(self, detector: Detector | DetectorSet, depth: DepthModel | None = None,
                 ranging: RangingOptions | None = None, chunk: int = 32) -> None:
        self.detector, self.depth, self.chunk = detector, depth, chunk
        self.r = ranging or RangingOptions()

    def detect(self, session: Session, frames: NDArray[np.int64], *,
               poses: FramePoses | None = None,
               progress: Callable[[int, int], None] | None = None) -> Detections:
        """Detect and range ``frames``. ``poses``: the pipeline's frame poses (computed from
        the service's options, :func:`hdmap.pipeline.poses.frame_poses`); a caller without
        them gets no upright turns and no ground ranging (both need the camera's attitude)."""
        if session.frames is None or session.intrinsics is None:
            raise BundleError(Problem("bundle.not_processable", "the session has no frames or "
                                      "no intrinsics", hint="record camera frames and write "
                                      "intrinsics.json"))
        idx = [int(f) for f in frames]
        cam = session.manifest.get("camera")
        height = float(cam.get("height_m", self.r.default_height_m)) if isinstance(
            cam, dict) else self.r.default_height_m
        parts: list[Detections] = []
        clock = {"decode": 0.0, "detect": 0.0, "depth": 0.0}
        upright = 0
        it = iter_frames(session.frames, idx)
        for start in range(0, len(idx), self.chunk):
            chunk = idx[start:start + self.chunk]
            t0 = time.perf_counter()
            images = [next(it) for _ in chunk]
            turns = [self._turn(session, poses, f) for f in chunk]
            images = [img if a is None else warp_level(img, a[0])
                      for img, a in zip(images, turns, strict=True)]
            upright += sum(a is not None for a in turns)
            t1 = time.perf_counter()
            found = self.detector(images, range(start, start + len(chunk))) if isinstance(
                self.detector, DetectorSet) else self.detector(images)
            clock["decode"] += t1 - t0
            clock["detect"] += time.perf_counter() - t1
            for f, img, boxes, turn in zip(chunk, images, found, turns, strict=True):
                part = self._range(session, f, img, boxes, poses, height, clock,
                                   None if turn is None else turn[1])
                if part is not None and turn is not None:
                    part = Detections(part.frame, part.cls, part.confidence,
                                      boxes_to_real(part.box_xyxy, turn[0]), part.depth_m)
                if part is not None:
                    parts.append(part)
            if progress is not None:
                progress(start + len(chunk), len(idx))
        meta: dict[str, object] = {"perception": self.name, "upright_frames": upright,
                                   "timings_s": {k: round(v, 4) for k, v in clock.items()}}
        if isinstance(self.detector, DetectorSet):  # what a strided detector saw (evidence)
            meta[FULLY_DETECTED] = [f for p, f in enumerate(idx) if self.detector.runs_all(p)]
        if not parts:
            empty = Detections.empty()
            return Detections(empty.frame, empty.cls, empty.confidence, empty.box_xyxy,
                              empty.depth_m, meta)
        return Detections(np.concatenate([p.frame for p in parts]),
                          np.concatenate([p.cls for p in parts]),
                          np.concatenate([p.confidence for p in parts]),
                          np.concatenate([p.box_xyxy for p in parts]),
                          np.concatenate([p.depth_m for p in parts]), meta)

    def _turn(self, session: Session, poses: FramePoses | None,
              f: int) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """For a frame to be detected level: the real -> level pixel map and the level
        camera's ``ned_from_camera``; None to detect it as it is."""
        k = session.intrinsics
        limit = self.r.upright_min_roll_deg
        if limit is None or poses is None or k is None or any(k.distortion):
            return None
        R = poses.ned_from_camera[f]
        if not np.isfinite(R).all():
            return None
        theta = level_roll(R)
        if abs(np.degrees(theta)) <= limit:
            return None
        return level_affine(k.K, theta), level_camera(R, theta)

    def _range(self, session: Session, f: int, img: NDArray[np.uint8], boxes: Boxes,
               poses: FramePoses | None, height: float,
               clock: dict[str, float] | None = None,
               ned_from_camera: NDArray[np.float64] | None = None) -> Detections | None:
        clock = clock if clock is not None else {"depth": 0.0}
        keep = boxes.name != ""
        xyxy, score, name = boxes.xyxy[keep], boxes.score[keep], boxes.name[keep]
        if not len(name):
            return None
        depth = np.full(len(name), np.nan)
        geometric = np.zeros(len(name), bool)  # ranged from the pose, no depth network
        if poses is not None:
            R = poses.ned_from_camera[f] if ned_from_camera is None else ned_from_camera
            geometric = self._plane_ranges(session, xyxy, name, R, height, depth)
        # the depth network runs only for frames with a box that plane ranging does not
        # cover: most frames need no depth map at all
        if self.depth is not None and (~geometric).any():
            t0 = time.perf_counter()
            learned = depth_at_boxes(self.depth(img), xyxy, self.r.window, self.r.mode)
            depth[~geometric] = learned.astype(np.float64)[~geometric]
            clock["depth"] += time.perf_counter() - t0
        return Detections(np.full(len(name), f, np.int64), name, score.astype(np.float64),
                          xyxy.astype(np.float64), depth)

    def _plane_ranges(self, session: Session, xyxy: NDArray[np.floating],
                      name: NDArray[np.str_], R: NDArray[np.float64], height: float,
                      depth: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Fill ``depth`` for the boxes plane ranging covers (standing classes from their
        box's foot, hanging classes from their box's centre); returns which it covered."""
        k = session.intrinsics
        assert k is not None
        raw = np.asarray(xyxy, dtype=np.float64)
        u = (raw[:, 0] + raw[:, 2]) / 2
        on_ground = np.isin(name, list(self.r.ground_classes))
        if on_ground.any():
            # ground_depth ranges the bottom-centre pixel: undistort that point itself, from
            # the detector's (distorted) box, and hand it on as a zero-width box
            foot = undistort_pixels(np.column_stack([u, raw[:, 3]]), k.K, k.distortion_model,
                                    k.distortion)
            und = np.column_stack([foot[:, 0], raw[:, 1], foot[:, 0], foot[:, 1]])
            depth[on_ground] = ground_depth(und[on_ground], k.K, R, height)
        covered = on_ground.copy()
        heights = dict(self.r.height_classes)
        hanging = np.isin(name, list(heights))
        if hanging.any():
            centre = undistort_pixels(np.column_stack([u, (raw[:, 1] + raw[:, 3]) / 2]), k.K,
                                      k.distortion_model, k.distortion)
            for cls in sorted(set(name[hanging].tolist())):
                m = np.flatnonzero(name == cls)
                z = height_depth(centre[m], k.K, R, heights[cls] - height)
                ok = np.isfinite(z)  # a ray too flat: the learned depth ranges it
                depth[m[ok]] = z[ok]
                covered[m[ok]] = True
        return covered


def models_dir() -> Path:
    """The reference models: ``HDMAP_MODELS_DIR`` or the repository's ``models/``."""
    env = os.environ.get("HDMAP_MODELS_DIR")
    return Path(env) if env else Path(__file__).resolve().parents[3] / "models"


DETECTORS = ("hdmap-det-s", "hdmap-det-coco")  # ours first, then the COCO real-image one
REAL_DETECTOR_EVERY = 3  # the COCO model on every 3rd keyframe (docs/perception.md, speed)


def load_detectors(d: Path, threads: int = 2, providers: tuple[str, ...] | None = None,
                   conf: float = 0.3, real_every: int = 1) -> DetectorSet:
    """The detectors of the model folder ``d`` as one: ``hdmap-det-s`` (required, on every
    keyframe) and ``hdmap-det-coco`` when present, on every ``real_every``-th keyframe
    (docs/perception.md: which model serves which class, and what the stride costs)."""
    found = [d / name / "manifest.json" for name in DETECTORS]
    chosen = [(m, 1 if k == 0 else real_every) for k, m in enumerate(found)
              if k == 0 or m.exists()]
    return DetectorSet([Detector(load_manifest(m), conf=conf, threads=threads,
                                 providers=providers) for m, _ in chosen],
                       every=[n for _, n in chosen])


def load_models(mdir: Path | None = None, threads: int = 2,
                ranging: RangingOptions | None = None,
                providers: str | tuple[str, ...] | None = None,
                real_every: int = REAL_DETECTOR_EVERY) -> OnnxPerception:
    """``OnnxPerception`` from the detectors of ``mdir`` (:func:`load_detectors`) and (when
    present) ``hdmap-depth-s``; ``providers``: onnxruntime's execution providers, in order
    (``HDMAP_ONNX_PROVIDERS``; those this build lacks are skipped, the CPU always last);
    ``real_every``: the real-image detector's keyframe stride (``HDMAP_REAL_DETECTOR_EVERY``)."""
    d = mdir or models_dir()
    chosen = available_providers(providers)
    depth = d / "hdmap-depth-s" / "manifest.json"
    return OnnxPerception(load_detectors(d, threads, chosen, real_every=real_every),
                          DepthModel(load_manifest(depth), threads, chosen)
                          if depth.exists() else None, ranging)
