"""``hdmap eval models``: the reference (or any) models on a held-out simulator split.

Detector: COCO-style AP@[.5:.95] and AP@0.5 (101-point interpolation, mean over the classes
present), over ground-truth boxes at least ``min_w`` x ``min_h`` pixels (smaller ones, and
predictions that match them, are ignored). Depth: AbsRel and RMSE over pixels with true depth
in 0.2-80 m. Ranging at the ground-truth boxes of objects standing on the ground: learned
depth (median window at the box centre) against ground-plane ranging from the true camera
pose, both against the true depth there. Latency: median per frame of each model here.
Real photos (``real``: real-image sets, :mod:`hdmap.perception.real_eval`): false boxes of
absent classes per real negative image at the detector's serving confidence (0.3), and AP on
labelled real positives.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from hdmap.geo.frames import NED_FROM_ENU
from hdmap.mapping.types import CLASSES
from hdmap.perception.depth import DepthModel, depth_at_boxes
from hdmap.perception.detector import Boxes, Detector
from hdmap.perception.ground import ground_depth
from hdmap.perception.manifest import load_manifest
from hdmap.perception.onnx import GROUND_CLASSES

PAPER = {"detector_ap": 0.166, "depth_absrel": 0.052, "detector_ms": 8.7, "depth_ms": 199.59,
         "hardware": "RTX 3070"}
F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Frame:
    image: Path
    boxes: F64  # (n, 4) xyxy original pixels
    cls: NDArray[np.int64]
    depth: NDArray[np.float32]
    K: F64 | None
    ned_from_camera: F64 | None
    height_m: float | None


def load_split(sim_dir: Path) -> list[Frame]:
    """Frames of ``sim_dir/train`` with labels, depth and (from the truth) the camera pose."""
    root = sim_dir / "train"
    sessions = {p.stem[:8]: json.loads(p.read_text())
                for p in (sim_dir / "truth" / "sessions").glob("*.json")}
    cams: dict[str, NDArray[np.float64]] = {}
    out = []
    for img in sorted((root / "images").glob("*.jpg")):
        sid8, f = img.stem.split("_")
        meta = sessions.get(sid8)
        lab = root / "labels" / f"{img.stem}.txt"
        rows = np.loadtxt(lab, ndmin=2) if lab.stat().st_size else np.zeros((0, 5))
        w, h = (meta["width"], meta["height"]) if meta else _read(img).shape[1::-1]
        cx, cy, bw, bh = rows[:, 1] * w, rows[:, 2] * h, rows[:, 3] * w, rows[:, 4] * h
        xyxy = np.column_stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2])
        raw = cv2.imread(str(root / "depth" / f"{img.stem}.png"), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise ValueError(f"no depth map for {img.name}")
        depth = np.asarray(raw, dtype=np.float32) / 256.0
        K = R = hgt = None
        if meta:
            sid = meta["session_id"]
            if sid not in cams:
                cams[sid] = np.loadtxt(sim_dir / "truth" / "sessions" / f"{sid}_camera.csv",
                                       delimiter=",", skiprows=1)
            row = cams[sid][int(f)]
            K = np.array(meta["K"])
            R = NED_FROM_ENU @ row[4:13].reshape(3, 3)
            hgt = float(row[3])
        out.append(Frame(img, xyxy, rows[:, 0].astype(np.int64), depth, K, R, hgt))
    if not out:
        raise ValueError(f"no frames in {root}: simulate with rendering (hdmap sim without "
                         "--no-render) to get a split")
    return out


def _iou(a: F64, b: F64) -> F64:
    x1 = np.maximum(a[:, None, 0], b[None, :, 0])
    y1 = np.maximum(a[:, None, 1], b[None, :, 1])
    x2 = np.minimum(a[:, None, 2], b[None, :, 2])
    y2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = (x2 - x1).clip(0) * (y2 - y1).clip(0)
    aa = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    bb = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / np.maximum(aa[:, None] + bb[None] - inter, 1e-9)


Truth = list[tuple[NDArray[np.float64], NDArray[np.bool_]]]  # per frame: boxes, counted


def _truth(frames: list[Frame], c: int, min_w: float, min_h: float) -> Truth:
    """Per frame the ground-truth boxes of class ``c`` and which count (not tiny)."""
    gts = []
    for fr in frames:
        b = fr.boxes[fr.cls == c]
        gts.append((b, ((b[:, 2] - b[:, 0]) >= min_w) & ((b[:, 3] - b[:, 1]) >= min_h)))
    return gts


def _match(preds: list[Boxes], gts: Truth, c: int, t: float) -> tuple[list[int], list[int]]:
    """Greedy matching of class ``c``'s predictions, best score first, at IoU ``t``: the
    true- and false-positive flags in score order (a match to a tiny box counts neither)."""
    dets = [(float(s), k, box) for k, p in enumerate(preds)
            for s, box, cc in zip(p.score, p.xyxy, p.cls, strict=True) if cc == c]
    dets.sort(key=lambda d: -d[0])
    used = [np.zeros(len(g[0]), bool) for g in gts]
    tp, fp = [], []
    for _, k, box in dets:
        b, big = gts[k]
        if len(b):
            ious = _iou(np.asarray(box, np.float64)[None], b)[0]
            ious[used[k]] = -1
            j = int(np.argmax(ious))
            if ious[j] >= t:
                used[k][j] = True
                if big[j]:
                    tp.append(1)
                    fp.append(0)
                continue  # matched an ignored (tiny) box: neither
        tp.append(0)
        fp.append(1)
    return tp, fp


def per_class(ranked: list[Boxes], serving: list[Boxes], frames: list[Frame],
              min_w: float = 4.0, min_h: float = 8.0) -> dict[str, dict[str, float | int]]:
    """Per class with ground truth: boxes, recall at IoU 0.5 of the ``serving`` detections
    (the serving confidence), and AP@0.5 of the ``ranked`` ones (a low confidence)."""
    out: dict[str, dict[str, float | int]] = {}
    for c, name in enumerate(CLASSES):
        gts = _truth(frames, c, min_w, min_h)
        n_gt = sum(int(big.sum()) for _, big in gts)
        if n_gt == 0:
            continue
        tp, _ = _match(serving, gts, c, 0.5)
        rtp, rfp = _match(ranked, gts, c, 0.5)
        out[name] = {"boxes": n_gt, "recall": round(sum(tp) / n_gt, 3),
                     "ap_50": round(_ap(np.array(rtp), np.array(rfp), n_gt), 4)}
    return out


def average_precision(preds: list[Boxes], frames: list[Frame], min_w: float = 4.0,
                      min_h: float = 8.0) -> dict[str, float]:
    """COCO-style AP at IoU 0.50:0.05:0.95 and at 0.5, mean over classes with ground truth."""
    thresholds = np.round(np.arange(0.5, 0.96, 0.05), 2)
    aps: dict[float, list[float]] = {t: [] for t in thresholds}
    for c in range(len(CLASSES)):
        gts = _truth(frames, c, min_w, min_h)
        n_gt = sum(int(big.sum()) for _, big in gts)
        if n_gt == 0:
            continue
        for t in thresholds:
            tp, fp = _match(preds, gts, c, t)
            aps[t].append(_ap(np.array(tp), np.array(fp), n_gt))
    mean = {t: float(np.mean(v)) if v else 0.0 for t, v in aps.items()}
    return {"ap_50_95": round(float(np.mean(list(mean.values()))), 4),
            "ap_50": round(mean[0.5], 4)}


def _ap(tp: NDArray[np.int64], fp: NDArray[np.int64], n_gt: int) -> float:
    if not len(tp):
        return 0.0
    ctp, cfp = np.cumsum(tp), np.cumsum(fp)
    recall = ctp / n_gt
    precision = ctp / np.maximum(ctp + cfp, 1e-9)
    precision = np.maximum.accumulate(precision[::-1])[::-1]
    grid = np.linspace(0, 1, 101)
    idx = np.searchsorted(recall, grid, side="left")
    return float(np.mean([precision[i] if i < len(precision) else 0.0 for i in idx]))


def evaluate(models_dir: Path, sim_dir: Path, threads: int = 2,
             real: Sequence[Path] = ()) -> dict[str, Any]:
    frames = load_split(sim_dir)
    out: dict[str, Any] = {"frames": len(frames), "paper": PAPER}
    det_m = models_dir / "hdmap-det-s" / "manifest.json"
    dep_m = models_dir / "hdmap-depth-s" / "manifest.json"
    depth_model = DepthModel(load_manifest(dep_m), threads) if dep_m.exists() else None
    if det_m.exists():
        det = Detector(load_manifest(det_m), conf=0.001, threads=threads, batch=1)
        preds, times = [], []
        for fr in frames:
            img = _read(fr.image)
            t = time.perf_counter()
            preds.append(det([img])[0])
            times.append(time.perf_counter() - t)
        out["detector"] = {**average_precision(preds, frames),
                           "latency_ms_median": round(1000 * float(np.median(times)), 2),
                           "input": f"{det.width}x{det.height}"}
        if real:
            from hdmap.perception.ensemble import DetectorSet
            from hdmap.perception.onnx import load_detectors
            from hdmap.perception.real_eval import evaluate_real

            serving = load_detectors(models_dir, threads)
            ranked = load_detectors(models_dir, threads, conf=0.001)
            out["real"] = [evaluate_real(serving, r, ap_det=ranked) for r in real]
            if len(serving.detectors) > 1:  # each model alone too, for the per-class table
                out["real_by_model"] = {
                    s.m.name: [evaluate_real(DetectorSet([s]), r, ap_det=DetectorSet([a]))
                               for r in real]
                    for s, a in zip(serving.detectors, ranked.detectors, strict=True)}
            out["serving"] = serving.serving()
    if depth_model is not None:
        absrel, sq, n, times = 0.0, 0.0, 0, []
        learned, ground = [], []
        for fr in frames:
            img = _read(fr.image)
            t = time.perf_counter()
            pred = depth_model(img)
            times.append(time.perf_counter() - t)
            ok = (fr.depth > 0.2) & (fr.depth < 80) & np.isfinite(pred)
            e = pred[ok] - fr.depth[ok]
            absrel += float(np.sum(np.abs(e) / fr.depth[ok]))
            sq += float(np.sum(e * e))
            n += int(ok.sum())
            rel_l, rel_g = _ranging(fr, pred)
            learned += rel_l
            ground += rel_g
        out["depth"] = {"absrel": round(absrel / max(n, 1), 4),
                        "rmse_m": round(float(np.sqrt(sq / max(n, 1))), 3),
                        "latency_ms_median": round(1000 * float(np.median(times)), 2),
                        "input": "x".join(str(v) for v in depth_model.input_size(
                            frames[0].depth.shape[1], frames[0].depth.shape[0]))}
        out["ranging"] = {"boxes": len(ground),
                          "learned_absrel_median": _med(learned),
                          "ground_plane_absrel_median": _med(ground)}
    return out


def _read(path: Path) -> NDArray[np.uint8]:
    img = cv2.imread(str(path))
    if img is None:
        raise ValueError(f"cannot read image {path}")
    return np.asarray(img, dtype=np.uint8)


def _med(v: list[float]) -> float | None:
    return round(float(np.median(v)), 4) if v else None


def _ranging(fr: Frame, pred: NDArray[np.float32]) -> tuple[list[float], list[float]]:
    """Relative errors at the ground-truth boxes of ground-standing classes."""
    if fr.K is None or fr.ned_from_camera is None or fr.height_m is None:
        return [], []
    names = np.array([CLASSES[c] for c in fr.cls]) if len(fr.cls) else np.empty(0, str)
    m = np.isin(names, list(GROUND_CLASSES)) & ((fr.boxes[:, 3] - fr.boxes[:, 1]) >= 8)
    if not m.any():
        return [], []
    b = fr.boxes[m]
    truth = depth_at_boxes(fr.depth.astype(np.float32), b, 3)
    lrn = depth_at_boxes(pred, b, 5)
    gnd = ground_depth(b, fr.K, fr.ned_from_camera, fr.height_m)
    ok = (truth > 0.2) & (truth < 80)
    with np.errstate(divide="ignore", invalid="ignore"):
        rl = np.abs(lrn - truth) / truth
        rg = np.abs(gnd - truth) / truth
    return ([float(x) for x in rl[ok & np.isfinite(rl)]],
            [float(x) for x in rg[ok & np.isfinite(rg)]])
