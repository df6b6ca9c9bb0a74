"""Photometric augmentations for the detector (a phone frame is never as clean as a rendered
one), and the real negatives: (H, W, 3) RGB uint8 in, same shape out; boxes do not move.

* :func:`motion_blur`: a line kernel of ``length`` px at ``angle`` degrees (a phone shaking
  or the car moving during the exposure);
* :func:`jpeg`: re-encoded at ``quality`` (the artefacts of a phone's video encoder);
* :func:`degrade`: either or both at random, each with probability ``p``;
* :func:`hsv_jitter`: hue, saturation and value moved at random (YOLO's HSV augmentation:
  a grey or white sky in the negatives becomes a blue, orange or dark one);
* :func:`negative_views`: random zoomed crops of a real negative letterboxed to the model
  input (more views of few photos; a negative has no boxes, so any crop is still one);
* :func:`lens_distortion`: the image as a lens with radial distortion ``k1`` (barrel when
  negative) would have drawn it, and its boxes with it (phones' wide lenses bend lines; the
  simulator's pinhole camera does not);
* :func:`positive_views`: the same for a real photo boxed by hand, its boxes carried into
  each crop (a box keeps its label when at least 60 % of it is in the crop, and a crop that
  keeps 5-60 % of any box is not drawn: a half-seen car is neither a car nor "nothing here").
"""

from __future__ import annotations

import cv2
import numpy as np

from hdmap.perception.detector import letterbox


def motion_blur(img: np.ndarray, length: int, angle_deg: float) -> np.ndarray:
    k = np.zeros((length, length), np.float32)
    k[length // 2, :] = 1.0
    rot = cv2.getRotationMatrix2D(((length - 1) / 2, (length - 1) / 2), angle_deg, 1.0)
    k = cv2.warpAffine(k, rot, (length, length))
    k /= max(float(k.sum()), 1e-6)
    return np.asarray(cv2.filter2D(img, -1, k), dtype=np.uint8)


def jpeg(img: np.ndarray, quality: int) -> np.ndarray:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return np.asarray(cv2.imdecode(buf, cv2.IMREAD_COLOR), dtype=np.uint8)


def degrade(img: np.ndarray, rng: np.random.Generator, p: float = 0.3) -> np.ndarray:
    if rng.random() < p:
        img = motion_blur(img, int(rng.integers(3, 12)), float(rng.uniform(-30, 30)))
    if rng.random() < p:
        img = jpeg(img, int(rng.integers(25, 80)))
    return img


def hsv_jitter(img: np.ndarray, rng: np.random.Generator, hue: float = 0.05,
               sat: float = 0.7, val: float = 0.4) -> np.ndarray:
    """RGB uint8: hue turned by up to ``hue`` of the circle, saturation and value scaled by
    1 +- ``sat`` / ``val`` (YOLOv5's hsv_h / hsv_s / hsv_v gains)."""
    gh, gs, gv = rng.uniform(-1, 1, 3) * (hue, sat, val) + (0.0, 1.0, 1.0)
    h, s, v = cv2.split(cv2.cvtColor(img, cv2.COLOR_RGB2HSV))
    x = np.arange(256, dtype=np.float32)
    lut_h = ((x + gh * 180) % 180).astype(np.uint8)
    lut_s = np.clip(x * gs, 0, 255).astype(np.uint8)
    lut_v = np.clip(x * gv, 0, 255).astype(np.uint8)
    hsv = cv2.merge((cv2.LUT(h, lut_h), cv2.LUT(s, lut_s), cv2.LUT(v, lut_v)))
    return np.asarray(cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB), dtype=np.uint8)


def negative_views(bgr: np.ndarray, n: int, width: int, height: int,
                   rng: np.random.Generator) -> list[np.ndarray]:
    """``n`` RGB views of a negative at the model input: the whole image first, then random
    crops of 40-100 % of each side (flips and brightness come later, in the loop)."""
    h, w = bgr.shape[:2]
    out = [np.ascontiguousarray(letterbox(bgr, width, height)[0][..., ::-1])]
    for _ in range(n - 1):
        s = float(rng.uniform(0.4, 1.0))
        cw, ch = max(16, int(w * s)), max(16, int(h * float(rng.uniform(0.4, 1.0))))
        x0, y0 = int(rng.integers(0, w - cw + 1)), int(rng.integers(0, h - ch + 1))
        view, _ = letterbox(bgr[y0:y0 + ch, x0:x0 + cw], width, height)
        out.append(np.ascontiguousarray(view[..., ::-1]))
    return out


KEEP_BOX = 0.6  # share of a box's area a crop must hold for the box to keep its label


def positive_views(bgr: np.ndarray, rows: np.ndarray, n: int, width: int, height: int,
                   rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` RGB views of a labelled photo at the model input with their boxes, (k, 5)
    [class, cx, cy, w, h] in input px: the whole image first, then random crops of 50-100 %
    of each side."""
    h, w = bgr.shape[:2]
    xyxy = np.column_stack([(rows[:, 1] - rows[:, 3] / 2) * w, (rows[:, 2] - rows[:, 4] / 2) * h,
                            (rows[:, 1] + rows[:, 3] / 2) * w, (rows[:, 2] + rows[:, 4] / 2) * h])
    out: list[tuple[np.ndarray, np.ndarray]] = []
    tries = 0
    while len(out) < n and tries < 20 * n:
        tries += 1
        if not out:
            x0, y0, cw, ch = 0, 0, w, h
        else:
            cw, ch = int(w * float(rng.uniform(0.5, 1.0))), int(h * float(rng.uniform(0.5, 1.0)))
            x0, y0 = int(rng.integers(0, w - cw + 1)), int(rng.integers(0, h - ch + 1))
        cut = np.column_stack([np.clip(xyxy[:, 0], x0, x0 + cw), np.clip(xyxy[:, 1], y0, y0 + ch),
                               np.clip(xyxy[:, 2], x0, x0 + cw), np.clip(xyxy[:, 3], y0, y0 + ch)])
        area = np.prod(np.maximum(xyxy[:, 2:] - xyxy[:, :2], 1e-6), axis=1)
        kept = np.prod(np.maximum(cut[:, 2:] - cut[:, :2], 0.0), axis=1) / area
        if ((kept > 0.05) & (kept < KEEP_BOX)).any():
            continue  # a box cut in half: neither an object nor nothing
        view, lb = letterbox(bgr[y0:y0 + ch, x0:x0 + cw], width, height)
        keep = kept >= KEEP_BOX
        c = cut[keep] - (x0, y0, x0, y0)
        lab = np.column_stack([rows[keep, 0], (c[:, 0] + c[:, 2]) / 2 * lb.ratio + lb.left,
                               (c[:, 1] + c[:, 3]) / 2 * lb.ratio + lb.top,
                               (c[:, 2] - c[:, 0]) * lb.ratio, (c[:, 3] - c[:, 1]) * lb.ratio])
        out.append((np.ascontiguousarray(view[..., ::-1]), lab.astype(np.float32)))
    return out


def lens_distortion(img: np.ndarray, rows: np.ndarray, k1: float,
                    focal_frac: float = 0.85) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) image and its (n, 5) [class, cx, cy, w, h] boxes in px, as seen through a
    lens with radial distortion ``k1`` (OpenCV's model, k2 = p1 = p2 = 0; focal length
    ``focal_frac`` x W, principal point at the centre). Each distorted pixel samples the
    pinhole image where ``cv2.undistortPoints`` puts it; each box becomes the bounding box of
    its distorted outline."""
    h, w = img.shape[:2]
    f = focal_frac * w
    k = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]])
    dist = np.array([k1, 0.0, 0.0, 0.0])
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    pts = np.stack([xx.ravel(), yy.ravel()], -1)[:, None, :]
    src = cv2.undistortPoints(pts, k, dist, P=k).reshape(h, w, 2)
    out = cv2.remap(img, src[..., 0], src[..., 1], cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=(114, 114, 114))
    if not len(rows):
        return np.asarray(out, dtype=np.uint8), rows
    t = np.linspace(0.0, 1.0, 16)
    boxes = []
    for c, cx, cy, bw, bh in rows:
        x0, y0, x1, y1 = cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2
        edge = np.concatenate([np.column_stack([x0 + (x1 - x0) * t, np.full_like(t, y0)]),
                               np.column_stack([x0 + (x1 - x0) * t, np.full_like(t, y1)]),
                               np.column_stack([np.full_like(t, x0), y0 + (y1 - y0) * t]),
                               np.column_stack([np.full_like(t, x1), y0 + (y1 - y0) * t])])
        ray = np.column_stack([(edge - k[:2, 2]) / f, np.ones(len(edge))])
        d, _ = cv2.projectPoints(ray, np.zeros(3), np.zeros(3), k, dist)
        d = d.reshape(-1, 2)
        lo = np.clip(d.min(axis=0), 0, (w, h))
        hi = np.clip(d.max(axis=0), 0, (w, h))
        if (hi - lo).min() > 1.0:
            boxes.append((c, *(lo + hi) / 2, *(hi - lo)))
    return np.asarray(out, dtype=np.uint8), np.array(boxes, np.float32).reshape(-1, 5)
