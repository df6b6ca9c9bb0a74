"""A detector over onnxruntime for the output layouts users export:

* ``v5``  -- YOLOv5 classic ``[B, N, 5 + nc]``: cx, cy, w, h (input pixels), objectness,
  class scores; score = objectness x class score;
* ``v8``  -- Ultralytics YOLOv5u / v8 / 11 ``[B, 4 + nc, N]``: cx, cy, w, h, class scores;
* ``e2e`` -- NMS-embedded / end-to-end ``[B, K, 6]``: x1, y1, x2, y2, score, class
  (the COCO CenterNet of ``models/hdmap-det-coco`` too: its top-100 heatmap peaks, which the
  manifest's ``"nms": true`` passes through class-wise NMS as well).

The layout is recognised from the output shape and the number of classes (manifest
``class_names``, else the ONNX metadata ``names``); with one class ``v5`` and ``e2e`` look
alike, so the manifest's ``layout`` decides. Images are letterboxed (pad 114) or, with the
manifest's ``input.resize`` ``"stretch"``, resized to the input (each axis its own scale);
the pixels are scaled as the manifest's ``normalization`` says (RGB 0-1 by default, or
0-255, mean / std, BGR) into NCHW or, with ``input.layout`` ``"nhwc"``, NHWC; inferred in
batches, filtered at ``conf`` (0.3), class-wise NMS, mapped back to original image pixels
(u right, v down) and named by our classes through the manifest.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from hdmap.perception.manifest import Manifest, ModelError, Normalization
from hdmap.perception.runtime import open_session

F32 = NDArray[np.float32]
Layout = Literal["v5", "v8", "e2e"]
PAD = 114


@dataclass(frozen=True, slots=True)
class Letterbox:
    """Input pixel = original pixel x ratio + offset (``ratio_y``: the vertical scale where a
    stretch gives each axis its own; None: the same as ``ratio``)."""

    ratio: float
    left: int
    top: int
    ratio_y: float | None = None


def letterbox(bgr: NDArray[np.uint8], width: int, height: int) -> tuple[NDArray[np.uint8],
                                                                           Letterbox]:
    """Resize keeping the aspect ratio, pad to ``width`` x ``height`` with 114 (YOLOv5)."""
    h, w = bgr.shape[:2]
    r = min(width / w, height / h)
    nw, nh = round(w * r), round(h * r)
    img = cv2.resize(bgr, (nw, nh), interpolation=cv2.INTER_LINEAR) if (nw, nh) != (w, h) \
        else bgr
    dw, dh = (width - nw) / 2, (height - nh) / 2
    top, left = round(dh - 0.1), round(dw - 0.1)
    out = cv2.copyMakeBorder(img, top, height - nh - top, left, width - nw - left,
                             cv2.BORDER_CONSTANT, value=(PAD, PAD, PAD))
    return np.asarray(out, dtype=np.uint8), Letterbox(r, left, top)


def stretch(bgr: NDArray[np.uint8], width: int, height: int) -> tuple[NDArray[np.uint8],
                                                                         Letterbox]:
    """Resize to ``width`` x ``height`` ignoring the aspect ratio (a model trained so)."""
    h, w = bgr.shape[:2]
    img = cv2.resize(bgr, (width, height), interpolation=cv2.INTER_LINEAR) if (
        width, height) != (w, h) else bgr
    return np.asarray(img, dtype=np.uint8), Letterbox(width / w, 0, 0, height / h)


def to_input(images: list[NDArray[np.uint8]], norm: Normalization, nhwc: bool) -> F32:
    """Resized BGR images (same size) -> the model's float32 input, scaled as ``norm`` says,
    ``[B, 3, H, W]`` or (``nhwc``) ``[B, H, W, 3]``. The default normalisation (RGB 0-1, no
    mean or std) is :func:`to_blob`'s fast path."""
    plain = norm.mean == (0.0, 0.0, 0.0) and norm.std == (1.0, 1.0, 1.0)
    if plain and norm.scale == "0-1" and norm.color == "rgb" and not nhwc:
        return to_blob(images)
    x = np.stack(images).astype(np.float32)
    if norm.color == "rgb":
        x = x[..., ::-1]
    if norm.scale == "0-1":
        x /= np.float32(255.0)
    if not plain:
        x = np.divide(x - np.asarray(norm.mean, np.float32), np.asarray(norm.std, np.float32),
                      dtype=np.float32)
    x = x if nhwc else x.transpose(0, 3, 1, 2)
    return np.ascontiguousarray(x, dtype=np.float32)


def to_blob(letterboxed: list[NDArray[np.uint8]]) -> F32:
    """Letterboxed BGR images (same size) -> the ``[B, 3, H, W]`` RGB 0-1 float32 input,
    written in place (one array, no intermediate copies); the same values as
    ``np.stack(rgb).astype(float32) / 255`` transposed."""
    h, w = letterboxed[0].shape[:2]
    x = np.empty((len(letterboxed), 3, h, w), np.float32)
    for k, img in enumerate(letterboxed):
        x[k] = img.transpose(2, 0, 1)[::-1]  # HWC BGR -> CHW RGB, uint8 -> float32
    x /= np.float32(255.0)
    return x


@dataclass(frozen=True, slots=True)
class Boxes:
    """Detections in one image: ``xyxy`` (n, 4) original pixels, ``score`` (n,), ``cls`` (n,)
    the model's class index, ``name`` (n,) our class name ('' when unmapped)."""

    xyxy: F32
    score: F32
    cls: NDArray[np.int64]
    name: NDArray[np.str_]


def nms(xyxy: F32, score: F32, cls: NDArray[np.int64], iou: float) -> NDArray[np.int64]:
    """Greedy class-wise non-maximum suppression; indices kept, best score first."""
    order = np.argsort(-score, kind="stable")
    keep: list[int] = []
    area = (xyxy[:, 2] - xyxy[:, 0]).clip(0) * (xyxy[:, 3] - xyxy[:, 1]).clip(0)
    suppressed = np.zeros(len(score), dtype=bool)
    for pos, i in enumerate(order):
        if suppressed[i]:
            continue
        keep.append(int(i))
        rest = order[pos + 1:]
        rest = rest[~suppressed[rest] & (cls[rest] == cls[i])]
        if not len(rest):
            continue
        x1 = np.maximum(xyxy[i, 0], xyxy[rest, 0])
        y1 = np.maximum(xyxy[i, 1], xyxy[rest, 1])
        x2 = np.minimum(xyxy[i, 2], xyxy[rest, 2])
        y2 = np.minimum(xyxy[i, 3], xyxy[rest, 3])
        inter = (x2 - x1).clip(0) * (y2 - y1).clip(0)
        ov = inter / np.maximum(area[i] + area[rest] - inter, 1e-9)
        suppressed[rest[ov > iou]] = True
    return np.array(keep, dtype=np.int64)


def recognise_layout(shape: tuple[int, ...], nc: int, hint: str | None = None) -> Layout:
    if hint in ("v5", "v8", "e2e"):
        return hint  # type: ignore[return-value]
    if len(shape) != 3:
        raise ModelError("model.unknown_layout", f"detector output has shape {shape}; expected "
                         "[B, N, 5+nc], [B, 4+nc, N] or [B, K, 6]")
    _, a, b = shape
    if nc == 1 and b == 6:
        raise ModelError("model.ambiguous_layout", "with one class [B, N, 6] may be YOLOv5 or "
                         "end-to-end", hint='set "layout": "v5" or "e2e" in the manifest')
    if b == 5 + nc:
        return "v5"
    if a == 4 + nc:
        return "v8"
    if b == 6:
        return "e2e"
    raise ModelError("model.unknown_layout", f"detector output {shape} fits no layout for "
                     f"{nc} classes", hint="check class_names in the manifest")


class Detector:
    def __init__(self, manifest: Manifest, conf: float = 0.3, iou: float = 0.45,
                 max_det: int = 300, threads: int = 2, batch: int = 8,
                 providers: tuple[str, ...] | None = None) -> None:
        if manifest.task != "detect":
            raise ModelError("model.bad_task", f"{manifest.name} is a {manifest.task} model")
        self.m, self.conf, self.iou, self.max_det = manifest, conf, iou, max_det
        self.session = open_session(manifest.file, threads, providers)
        meta = self.session.get_modelmeta().custom_metadata_map
        self.names = list(manifest.class_names) or _names(meta.get("names"))
        if not self.names:
            raise ModelError("model.no_class_names", f"{manifest.name}: no class names in the "
                             "manifest or the model metadata", hint="add class_names")
        inp = self.session.get_inputs()[0]
        self.input_name = inp.name
        self.nhwc = manifest.input_layout == "nhwc"
        self.fit = stretch if manifest.input_resize == "stretch" else letterbox
        shp = inp.shape
        hw = (shp[1], shp[2]) if self.nhwc else (shp[2], shp[3])
        imgsz = _imgsz(meta.get("imgsz"))
        self.width = manifest.input_width or (hw[1] if isinstance(hw[1], int) else None) or (
            imgsz[1] if imgsz else 640)
        self.height = manifest.input_height or (hw[0] if isinstance(hw[0], int) else None) or (
            imgsz[0] if imgsz else 640)
        self.e2e_nms = bool(manifest.extra.get("nms", False))
        self.batch = batch if not isinstance(shp[0], int) else max(1, int(shp[0]))
        self.layout: Layout | None = manifest.extra.get("layout")
        self.recognised: Layout | None = None  # the layout of the last output decoded
        self.ours = np.array([manifest.our_class(n) or "" for n in self.names])

    def __call__(self, images: list[NDArray[np.uint8]]) -> list[Boxes]:
        """BGR images (any sizes) -> boxes per image, in original pixels."""
        out: list[Boxes] = []
        for start in range(0, len(images), self.batch):
            chunk = images[start:start + self.batch]
            boxed = [self.fit(im, self.width, self.height) for im in chunk]
            x = to_input([b[0] for b in boxed], self.m.normalization, self.nhwc)
            (y,) = self.session.run(None, {self.input_name: x})[:1]
            y = np.asarray(y)
            layout = self.layout or recognise_layout(tuple(y.shape), len(self.names))
            self.recognised = layout
            for k, (im, (_, lb)) in enumerate(zip(chunk, boxed, strict=True)):
                out.append(self._decode(y[k], layout, lb, im.shape[1], im.shape[0]))
        return out

    def _decode(self, y: F32, layout: Layout, lb: Letterbox, w: int, h: int) -> Boxes:
        if layout == "e2e":
            xyxy, score, cls = y[:, :4].astype(np.float32), y[:, 4], y[:, 5].astype(np.int64)
            ok = score >= self.conf
            xyxy, score, cls = xyxy[ok], score[ok], cls[ok]
            if self.e2e_nms:
                keep = nms(xyxy, score.astype(np.float32), cls, self.iou)[: self.max_det]
                xyxy, score, cls = xyxy[keep], score[keep], cls[keep]
        else:
            p = y if layout == "v5" else y.T
            cls_scores = p[:, 5:] * p[:, 4:5] if layout == "v5" else p[:, 4:]
            cls = np.argmax(cls_scores, axis=1).astype(np.int64)
            score = cls_scores[np.arange(len(cls)), cls]
            ok = score >= self.conf
            c = p[ok, :4]
            xyxy = np.column_stack([c[:, 0] - c[:, 2] / 2, c[:, 1] - c[:, 3] / 2,
                                    c[:, 0] + c[:, 2] / 2, c[:, 1] + c[:, 3] / 2]).astype(
                np.float32)
            score, cls = score[ok], cls[ok]
            keep = nms(xyxy, score.astype(np.float32), cls, self.iou)[: self.max_det]
            xyxy, score, cls = xyxy[keep], score[keep], cls[keep]
        xyxy = xyxy.copy()
        xyxy[:, [0, 2]] = ((xyxy[:, [0, 2]] - lb.left) / lb.ratio).clip(0, w)
        xyxy[:, [1, 3]] = ((xyxy[:, [1, 3]] - lb.top) / (lb.ratio_y or lb.ratio)).clip(0, h)
        names = self.ours[cls.clip(0, len(self.ours) - 1)] if len(cls) else np.empty(0, str)
        return Boxes(xyxy.astype(np.float32), score.astype(np.float32), cls, names)


def _names(raw: str | None) -> list[str]:
    """Ultralytics stores ``names`` as a dict literal ``{0: 'person', ...}`` (or a list)."""
    if not raw:
        return []
    v = ast.literal_eval(raw)
    if isinstance(v, dict):
        return [str(v[k]) for k in sorted(v)]
    return [str(x) for x in v]


def _imgsz(raw: str | None) -> tuple[int, int] | None:
    if not raw:
        return None
    v = ast.literal_eval(raw)
    if isinstance(v, int):
        return v, v
    return int(v[0]), int(v[1])
