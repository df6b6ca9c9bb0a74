"""Where the accuracy benchmark loses a change (``hdmap bench accuracy --perception onnx``).

A truly added object that the map did not gain is blamed on the first stage that fell short
of the ``need`` (``adding_threshold + 1``) sessions an add requires:

* ``not enough sessions``: fewer sessions faced it (its true box, noise-free, in at least
  ``min_samples`` of the session's keyframes);
* ``not detected``: faced by enough, but fewer sessions detected it (a same-class box with
  IoU >= 0.3 on its true box in ``min_samples`` keyframes);
* ``badly ranged``: detected by enough, but fewer sessions located an observation of its
  class within the matching distance of it;
* ``not matched``: enough good observations, yet no add (matched to a map object, the
  duplicate guard, or split across candidate clusters).

A truly removed object that stayed is blamed on ``matched in error`` when some session
matched an observation to it (something else detected and located there), else on ``not
enough sessions`` (too few, or too weak, sessions faced it).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hdmap.bundle.model import Session
from hdmap.geo.geodesy import enu_from_geodetic
from hdmap.lab.sim.oracle import OraclePerception
from hdmap.lab.sim.world import World
from hdmap.mapping.types import MapObject, Observation, Params
from hdmap.ports import FULLY_DETECTED, Detections, FramePoses, Perception

STAGES_ADD = ("not enough sessions", "not detected", "badly ranged", "not matched")
STAGES_DELETE = ("not enough sessions", "matched in error")


@dataclass(slots=True)
class Seen:
    """One session's perception output: its keyframe times (ns) and detections."""

    t_ns: NDArray[np.int64]
    frames: NDArray[np.int64]
    detections: Detections


@dataclass(slots=True)
class CachedPerception:
    """Runs ``inner`` once per session; later calls for the same session (the other delete
    rules) reuse its detections, which stay here for :func:`lost_changes`."""

    inner: Perception
    seen: dict[str, Seen] = field(default_factory=dict)
    name: str = ""
    # detections kept on disk too, under a key naming everything they depend on (models,
    # ranging and pose options): a later run in the same work directory reuses them
    disk: Path | None = None
    key: str = ""

    def __post_init__(self) -> None:
        self.name = self.inner.name

    def detect(self, session: Session, frames: NDArray[np.int64], *,
               poses: FramePoses | None = None,
               progress: Callable[[int, int], None] | None = None) -> Detections:
        sid = session.session_id
        if sid not in self.seen:
            det = self._load(sid, frames)
            if det is None:
                det = self.inner.detect(session, frames, poses=poses, progress=progress)
                self._save(sid, frames, det)
            t = np.zeros(len(frames), np.int64) if session.frames is None else \
                session.frames.t_ns[np.asarray(frames, dtype=np.int64)]
            self.seen[sid] = Seen(np.asarray(t, np.int64), np.asarray(frames, np.int64), det)
        return self.seen[sid].detections


    def _file(self, sid: str) -> Path | None:
        return None if self.disk is None else self.disk / f"{self.key}-{sid}.npz"

    def _load(self, sid: str, frames: NDArray[np.int64]) -> Detections | None:
        f = self._file(sid)
        if f is None or not f.exists():
            return None
        with np.load(f, allow_pickle=False) as z:
            if not np.array_equal(z["keys"], frames):
                return None
            meta: dict[str, object] = {"perception": self.name, "cached": True}
            if "full" in z.files:  # the frames every detector ran on (evidence images)
                meta[FULLY_DETECTED] = [int(f) for f in z["full"]]
            return Detections(z["frame"], z["cls"], z["conf"], z["box"], z["depth"], meta)

    def _save(self, sid: str, frames: NDArray[np.int64], d: Detections) -> None:
        f = self._file(sid)
        if f is None:
            return
        f.parent.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, Any] = {"keys": np.asarray(frames, np.int64), "frame": d.frame,
                                  "cls": d.cls, "conf": d.confidence, "box": d.box_xyxy,
                                  "depth": d.depth_m}
        full = d.meta.get(FULLY_DETECTED)
        if isinstance(full, list):
            arrays["full"] = np.asarray(full, np.int64)
        np.savez(f, **arrays)


def _iou(a: tuple[float, float, float, float], b: NDArray[np.float64]) -> NDArray[np.float64]:
    w = np.clip(np.minimum(a[2], b[:, 2]) - np.maximum(a[0], b[:, 0]), 0, None)
    h = np.clip(np.minimum(a[3], b[:, 3]) - np.maximum(a[1], b[:, 1]), 0, None)
    inter = w * h
    area = (a[2] - a[0]) * (a[3] - a[1]) + (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]) - inter
    return np.asarray(inter / np.maximum(area, 1e-9), dtype=np.float64)


def _face_and_detect(oracle: OraclePerception, seen: dict[str, Seen], targets: set[int],
                     iou_min: float = 0.3) -> tuple[dict[int, dict[str, int]],
                                                    dict[int, dict[str, int]]]:
    """Per target (index into ``world.after``) and session: keyframes whose noise-free view
    holds its box, and those of them where a same-class detection overlaps it."""
    faced: dict[int, dict[str, int]] = {i: {} for i in targets}
    hit: dict[int, dict[str, int]] = {i: {} for i in targets}
    for sid, s in seen.items():
        cam = oracle.cameras.get(sid)
        if cam is None:
            continue
        cf = np.clip(np.searchsorted(cam.t_ns, s.t_ns), 0, max(len(cam.t_ns) - 1, 0))
        det = s.detections
        for f, c in zip(s.frames, cf, strict=True):
            boxes = [tb for tb in oracle.truth_boxes(cam, int(c)) if tb.index in targets]
            if not boxes:
                continue
            mine = det.frame == f
            for tb in boxes:
                faced[tb.index][sid] = faced[tb.index].get(sid, 0) + 1
                same = mine & (det.cls == oracle.cls[tb.index])
                if same.any() and (_iou(tb.box_xyxy, det.box_xyxy[same]) >= iou_min).any():
                    hit[tb.index][sid] = hit[tb.index].get(sid, 0) + 1
    return faced, hit


def lost_changes(world: World, oracle: OraclePerception, seen: dict[str, Seen],
                 observations: Sequence[Observation], final: Sequence[MapObject],
                 found: set[str], params: Params) -> dict[str, dict[str, str]]:
    """``{"add": {object_id: stage}, "delete": {object_id: stage}}`` for every true change
    not ``found`` (see the module docstring)."""
    need = params.adding_threshold + 1
    after_ix = {lm.object_id: i for i, lm in enumerate(world.after)}
    lost_adds = sorted(a for a in world.added if a not in found)
    targets = {after_ix[a] for a in lost_adds}
    faced, hit = _face_and_detect(oracle, seen, targets)
    origin = np.array(world.origin_llh)
    out: dict[str, dict[str, str]] = {"add": {}, "delete": {}}
    obs_enu = enu_from_geodetic(np.array([o.llh for o in observations]).reshape(-1, 3),
                                origin) if observations else np.empty((0, 3))
    obs_cls = np.array([o.cls for o in observations])
    obs_sid = np.array([o.session_id for o in observations])
    for a in lost_adds:
        i = after_ix[a]
        lm = world.after[i]
        mf = params.min_samples.get(lm.cls, 3)
        n_faced = sum(1 for n in faced[i].values() if n >= mf)
        n_hit = sum(1 for n in hit[i].values() if n >= mf)
        near = (obs_cls == lm.cls) & (np.linalg.norm(
            obs_enu[:, :2] - np.array(lm.box.centre[:2]), axis=1) <= params.match_radius(
                lm.cls)) if len(obs_cls) else np.zeros(0, bool)
        n_ranged = len(set(obs_sid[near].tolist()))
        out["add"][a] = ("not enough sessions" if n_faced < need else "not detected"
                         if n_hit < need else "badly ranged" if n_ranged < need
                         else "not matched")
    by_id = {o.object_id: o for o in final}
    for r in sorted(set(world.removed) - found):
        o = by_id.get(r)
        out["delete"][r] = "matched in error" if o is not None and o.seen_by else \
            "not enough sessions"
    return out


def count_stages(lost: dict[str, dict[str, str]]) -> dict[str, dict[str, int]]:
    return {"add": {s: sum(1 for v in lost["add"].values() if v == s) for s in STAGES_ADD},
            "delete": {s: sum(1 for v in lost["delete"].values() if v == s)
                       for s in STAGES_DELETE}}
