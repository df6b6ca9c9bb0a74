"""The simulator's training export (``DIR/train``: images, YOLO labels, depth PNGs) as arrays.

Images are letterboxed to the model's input (pad 114) exactly as ``hdmap.perception``
does at inference, so training and serving see the same pixels."""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from hdmap.perception.detector import letterbox


@dataclass(frozen=True)
class Sample:
    name: str
    image: Path
    label: Path
    depth: Path


def samples(root: Path) -> list[Sample]:
    out = []
    for img in sorted((root / "images").glob("*.jpg")):
        out.append(Sample(img.stem, img, root / "labels" / f"{img.stem}.txt",
                          root / "depth" / f"{img.stem}.png"))
    if not out:
        raise SystemExit(f"no training images under {root}/images; run hdmap sim first")
    return out


def split(items: list[Sample], val_fraction: float = 0.15) -> tuple[list[Sample], list[Sample]]:
    """Deterministic split by session (the name's prefix), so frames of one drive stay
    together."""
    val = [s for s in items if zlib.crc32(s.name.split("_")[0].encode()) % 100 <
           val_fraction * 100]
    names = {s.name for s in val}
    return [s for s in items if s.name not in names], val


def read_detection(s: Sample) -> tuple[np.ndarray, np.ndarray]:
    """The frame as stored (H, W, 3) BGR uint8, and (n, 5) [class, cx, cy, w, h] normalised."""
    bgr = cv2.imread(str(s.image))
    rows = np.loadtxt(s.label, ndmin=2) if s.label.stat().st_size else np.zeros((0, 5))
    return bgr, rows.astype(np.float32)


def letterboxed(bgr: np.ndarray, rows: np.ndarray, width: int, height: int,
                min_px: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) RGB uint8 letterboxed to the model input, and (n, 5) [class, cx, cy, w, h]
    in input px (boxes under ``min_px`` high or half that wide dropped)."""
    img, lb = letterbox(bgr, width, height)
    h0, w0 = bgr.shape[:2]
    rows = rows.copy()
    if len(rows):
        rows[:, 1] = rows[:, 1] * w0 * lb.ratio + lb.left
        rows[:, 2] = rows[:, 2] * h0 * lb.ratio + lb.top
        rows[:, 3] *= w0 * lb.ratio
        rows[:, 4] *= h0 * lb.ratio
        rows = rows[(rows[:, 3] >= min_px / 2) & (rows[:, 4] >= min_px)]
    return np.ascontiguousarray(img[..., ::-1]), rows.astype(np.float32)


def load_depth(s: Sample, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) RGB uint8 resized, and (H, W) depth in metres (0 = no depth)."""
    bgr = cv2.imread(str(s.image))
    img = cv2.resize(bgr, (width, height), interpolation=cv2.INTER_AREA)
    d = cv2.imread(str(s.depth), cv2.IMREAD_UNCHANGED).astype(np.float32) / 256.0
    d = cv2.resize(d, (width, height), interpolation=cv2.INTER_NEAREST)
    return np.ascontiguousarray(img[..., ::-1]), d
