"""A monocular depth model over onnxruntime: output ``[B, 1, H, W]`` or ``[B, H, W]`` in
metres; input normalised as the manifest says; dynamic input sides rounded to the model's
multiple (14 for ViT patches, 32 for CNNs); depth resized back to the image; values outside
``min_depth_m``-``max_depth_m`` (0.2-80 m) are NaN (not trusted)."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from hdmap.perception.manifest import Manifest, ModelError
from hdmap.perception.runtime import open_session

F32 = NDArray[np.float32]


def normalise(bgr: NDArray[np.uint8], manifest: Manifest) -> F32:
    """``[3, H, W]`` float32, written in place into one array: channels as the manifest says,
    0-1 if asked, minus mean, over std (a zero mean and a unit std are skipped: exact)."""
    n = manifest.normalization
    img = bgr[..., ::-1] if n.color == "rgb" else bgr
    x = np.empty((3, *bgr.shape[:2]), np.float32)
    x[...] = img.transpose(2, 0, 1)
    if n.scale == "0-1":
        x /= np.float32(255.0)
    mean, std = np.array(n.mean, np.float32), np.array(n.std, np.float32)
    if (mean != 0).any():
        x -= mean[:, None, None]
    if (std != 1).any():
        x /= std[:, None, None]
    return x


def round_to(v: int, multiple: int) -> int:
    return max(multiple, round(v / multiple) * multiple)


class DepthModel:
    def __init__(self, manifest: Manifest, threads: int = 2,
                 providers: tuple[str, ...] | None = None) -> None:
        if manifest.task != "depth":
            raise ModelError("model.bad_task", f"{manifest.name} is a {manifest.task} model")
        self.m = manifest
        self.session = open_session(manifest.file, threads, providers)
        inp = self.session.get_inputs()[0]
        self.input_name = inp.name
        self.static = (inp.shape[2], inp.shape[3]) if all(
            isinstance(s, int) for s in inp.shape[2:4]) else None

    def input_size(self, w: int, h: int) -> tuple[int, int]:
        if self.m.input_width and self.m.input_height:
            return self.m.input_width, self.m.input_height
        if self.static:
            return int(self.static[1]), int(self.static[0])
        return round_to(w, self.m.multiple), round_to(h, self.m.multiple)

    def __call__(self, bgr: NDArray[np.uint8]) -> F32:
        """(H, W) depth in metres for a BGR image (NaN outside the trusted range)."""
        h, w = bgr.shape[:2]
        iw, ih = self.input_size(w, h)
        img = np.asarray(cv2.resize(bgr, (iw, ih), interpolation=cv2.INTER_AREA), np.uint8) \
            if (iw, ih) != (w, h) else bgr
        (y,) = self.session.run(None, {self.input_name: normalise(img, self.m)[None]})[:1]
        d = np.asarray(y, dtype=np.float32)
        if d.ndim == 4:
            d = d[:, 0]
        if d.ndim != 3:
            raise ModelError("model.bad_depth_output", f"depth output has shape {y.shape}; "
                             "expected [B, 1, H, W] or [B, H, W]")
        out = cv2.resize(d[0], (w, h), interpolation=cv2.INTER_LINEAR) if d.shape[1:] != (
            h, w) else d[0]
        out = out.astype(np.float32)
        out[(out < self.m.min_depth_m) | (out > self.m.max_depth_m) | ~np.isfinite(out)] = np.nan
        return out


def depth_at_boxes(depth: F32, xyxy: NDArray[np.floating], window: int = 5,
                   mode: str = "median") -> F32:
    """Depth at each box centre: the median of the valid pixels in a ``window`` x ``window``
    patch (``mode="median"``), or the single centre pixel as in the paper (``"center"``)."""
    h, w = depth.shape
    out = np.full(len(xyxy), np.nan, np.float32)
    for i, b in enumerate(np.asarray(xyxy, dtype=np.float64)):
        u = int(np.clip(round((b[0] + b[2]) / 2), 0, w - 1))
        v = int(np.clip(round((b[1] + b[3]) / 2), 0, h - 1))
        if mode == "center":
            out[i] = depth[v, u]
            continue
        r = window // 2
        patch = depth[max(v - r, 0):v + r + 1, max(u - r, 0):u + r + 1]
        vals = patch[np.isfinite(patch)]
        out[i] = float(np.median(vals)) if len(vals) else np.nan
    return out
