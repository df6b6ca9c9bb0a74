"""A detector on real photos (issue 19): false boxes on real negatives, AP on real positives.

A real-image set is a folder with ``index.csv`` (``tests/data/real_images``, built by
``scripts/make_real_images.py``): per image its ``file``, ``split`` (``train`` images were
used by hard-negative fine-tuning, ``eval`` ones never), ``present`` (the space-separated
classes in the scene) and ``labelled`` (``yes``: ``labels/<stem>.txt`` holds every object of
our classes as YOLO rows, class index in :data:`hdmap.mapping.types.CLASSES` order). A folder
without ``index.csv`` is taken as negatives only (every ``*.jpg`` / ``*.png``, nothing
present), e.g. ``../shared/data/real/phone-photos``.

A *false box* is a box, at the detector's confidence (0.3), of a class that is not present
in the image: on a photo of a cathedral front any ``traffic_light`` is one.
"""

from __future__ import annotations

import csv
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from hdmap.mapping.types import CLASSES
from hdmap.perception.detector import Boxes, Detector
from hdmap.perception.ensemble import DetectorSet

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")


@dataclass(frozen=True, slots=True)
class RealImage:
    path: Path
    split: str
    present: frozenset[str]
    labels: Path | None  # YOLO rows when every object is labelled


def load_set(root: Path) -> list[RealImage]:
    """The images of a real-image set (``index.csv``) or of a plain folder (negatives)."""
    index = root / "index.csv"
    if not index.exists():
        files = sorted(p for p in root.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise ValueError(f"no index.csv and no images in {root}")
        return [RealImage(p, "eval", frozenset(), None) for p in files]
    out = []
    with index.open(newline="") as f:
        for row in csv.DictReader(f):
            present = frozenset(row.get("present", "").split())
            unknown = present - set(CLASSES)
            if unknown:
                raise ValueError(f"{index}: unknown classes {sorted(unknown)} for {row['file']}")
            p = root / row["file"]
            lab = root / "labels" / f"{p.stem}.txt" if row.get("labelled") == "yes" else None
            out.append(RealImage(p, row.get("split", "eval"), present, lab))
    return out


def false_boxes(boxes: Boxes, present: frozenset[str]) -> Counter[str]:
    """Boxes of classes not in the scene, per class (unmapped model classes are ignored)."""
    return Counter(str(n) for n in boxes.name if n and n not in present)


def _ours(b: Boxes) -> Boxes:
    """The boxes with ``cls`` re-indexed to our CLASSES by name (-1: none of ours), which is
    what :func:`hdmap.perception.evaluate.average_precision` compares with the labels."""
    idx = {c: i for i, c in enumerate(CLASSES)}
    cls = np.array([idx.get(str(n), -1) for n in b.name], np.int64)
    return Boxes(b.xyxy, b.score, cls, b.name)


def _read(path: Path) -> NDArray[np.uint8]:
    img = cv2.imread(str(path))
    if img is None:
        raise ValueError(f"cannot read image {path}")
    return np.asarray(img, dtype=np.uint8)


def _labels(path: Path, wh: tuple[int, int]) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    rows = np.loadtxt(path, ndmin=2) if path.stat().st_size else np.zeros((0, 5))
    w, h = wh
    cx, cy, bw, bh = rows[:, 1] * w, rows[:, 2] * h, rows[:, 3] * w, rows[:, 4] * h
    return (np.column_stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2]),
            rows[:, 0].astype(np.int64))


def evaluate_real(det: Detector | DetectorSet, root: Path,
                  ap_det: Detector | DetectorSet | None = None) -> dict[str, Any]:
    """Per split of the set: images, negatives (images with nothing present), false boxes
    per negative image (mean, max, per class), false boxes per image of absent classes over
    all images, and, where images are labelled, AP on them with ``ap_det`` (a detector at a
    low confidence, as AP needs the whole ranking)."""
    from hdmap.perception.evaluate import Frame, average_precision, per_class

    images = load_set(root)
    out: dict[str, Any] = {"set": str(root), "conf": det.conf}
    for split in sorted({im.split for im in images}):
        part = [im for im in images if im.split == split]
        per_image, per_class_neg = [], Counter[str]()
        by_image: dict[str, int] = {}
        neg_counts: list[int] = []
        frames, preds, served = [], [], []
        for im in part:
            img = _read(im.path)
            found = det([img])[0]
            fb = false_boxes(found, im.present)
            per_image.append(sum(fb.values()))
            by_image[im.path.stem] = sum(fb.values())
            if not im.present:
                neg_counts.append(sum(fb.values()))
                per_class_neg += fb
            if im.labels is not None and ap_det is not None:
                xyxy, cls = _labels(im.labels, (img.shape[1], img.shape[0]))
                frames.append(Frame(im.path, xyxy, cls, np.zeros((1, 1), np.float32),
                                    None, None, None))
                preds.append(_ours(ap_det([img])[0]))
                served.append(_ours(found))
        res: dict[str, Any] = {
            "images": len(part), "negatives": len(neg_counts),
            "false_per_negative": round(float(np.mean(neg_counts)), 3) if neg_counts else None,
            "false_max_negative": max(neg_counts) if neg_counts else None,
            "false_by_class_negatives": dict(per_class_neg.most_common()),
            "false_absent_per_image": round(float(np.mean(per_image)), 3),
            "positives_labelled": len(frames),
            "false_absent_by_image": by_image,
        }
        if frames:
            res["ap"] = average_precision(preds, frames)
            res["per_class"] = per_class(preds, served, frames)
        out[split] = res
    return out
