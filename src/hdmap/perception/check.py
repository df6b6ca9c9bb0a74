"""``hdmap models check``: validate a model folder (manifests and ``.onnx`` files of a detector
and/or a depth model), run the models on one image and draw what they found.

A folder is checked whole: every manifest (``DIR/manifest.json`` and ``DIR/*/manifest.json``)
is loaded (sha256, task, class map), each model is opened with onnxruntime and run on the
image; the detector's output layout is recognised from its output shape. Every problem is a
:class:`~hdmap.perception.manifest.ModelError` code in the report (nothing is raised):
besides the manifest and layout codes, ``model.no_manifest`` (no manifest in the folder),
``model.no_known_classes`` (none of the detector's class names is one of ours or maps onto
one: a COCO model without a ``class_map``), ``model.run_failed`` (onnxruntime cannot run the
model on an input of the expected size) and ``model.image_unreadable``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from hdmap.mapping.types import CLASSES
from hdmap.perception.depth import DepthModel
from hdmap.perception.detector import Boxes, Detector
from hdmap.perception.manifest import Manifest, ModelError, load_manifest

U8 = NDArray[np.uint8]

# one BGR colour per class of ours (boxes and labels); model names mapping to none are grey
CLASS_COLOURS: dict[str, tuple[int, int, int]] = dict(zip(CLASSES, [
    (255, 255, 255), (160, 160, 0), (0, 255, 0), (255, 160, 0), (255, 0, 255), (0, 0, 255),
    (0, 128, 255), (0, 200, 255), (255, 255, 0), (255, 0, 0), (128, 0, 255), (0, 255, 160),
], strict=True))
UNMAPPED_COLOUR = (150, 150, 150)


@dataclass(slots=True)
class ModelCheck:
    """One model's result: its manifest, what was found, and its problems (codes)."""

    manifest_path: str
    name: str = ""
    task: str = ""
    problems: list[dict[str, str]] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.problems


@dataclass(slots=True)
class CheckReport:
    folder: str
    image: str
    models: list[ModelCheck] = field(default_factory=list)
    problems: list[dict[str, str]] = field(default_factory=list)  # of the folder or image
    out: str = ""

    @property
    def ok(self) -> bool:
        return not self.problems and all(m.ok for m in self.models)

    def to_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "folder": self.folder, "image": self.image, "out": self.out,
                "problems": self.problems,
                "models": [{"manifest": m.manifest_path, "name": m.name, "task": m.task,
                            "ok": m.ok, "problems": m.problems, **m.info}
                           for m in self.models]}


def problem_dict(exc: ModelError) -> dict[str, str]:
    p = exc.problem
    return {"code": p.code, "message": p.message, "file": p.file or "", "hint": p.hint or ""}


def find_manifests(folder: Path) -> list[Path]:
    """``folder/manifest.json`` and ``folder/*/manifest.json``, sorted."""
    own = folder / "manifest.json"
    return ([own] if own.is_file() else []) + sorted(folder.glob("*/manifest.json"))


def read_image(path: Path) -> U8:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ModelError("model.image_unreadable", f"cannot read {path} as an image",
                         str(path), "give a PNG or JPEG file")
    return np.asarray(img, dtype=np.uint8)


@dataclass(slots=True)
class Found:
    """What the first detector and the first depth model found on the image (for drawing)."""

    boxes: Boxes | None = None
    names: list[str] | None = None  # the detector's own class names, by index
    depth_m: NDArray[np.float32] | None = None
    max_depth_m: float = 80.0


def check_folder(folder: Path, image: U8, image_name: str = "synthetic",
                 conf: float = 0.3, threads: int = 2) -> tuple[CheckReport, Found]:
    """Check every model in ``folder`` on the BGR ``image``."""
    report = CheckReport(str(folder), image_name)
    found = Found()
    paths = find_manifests(folder) if folder.is_dir() else []
    if not paths:
        report.problems.append(problem_dict(ModelError(
            "model.no_manifest", f"no manifest.json in {folder} or its sub-folders", str(folder),
            "put each model's .onnx with a manifest.json (docs/perception.md) in the folder")))
        return report, found
    for p in paths:
        mc = ModelCheck(str(p))
        report.models.append(mc)
        try:
            m = load_manifest(p)
            mc.name, mc.task = m.name, m.task
            mc.info.update({"file": str(m.file), "version": m.version, "licence": m.licence})
            if m.task == "detect":
                det, b = _check_detector(m, image, conf, threads, mc)
                if found.boxes is None:
                    found.boxes, found.names = b, list(det.names)
            else:
                d = _check_depth(m, image, threads, mc)
                if found.depth_m is None:
                    found.depth_m, found.max_depth_m = d, m.max_depth_m
        except ModelError as exc:
            mc.problems.append(problem_dict(exc))
    return report, found


def _run(what: str, m: Manifest, fn: Any) -> Any:
    try:
        return fn()
    except ModelError:
        raise
    except Exception as exc:  # onnxruntime raises its own untyped errors at run time
        raise ModelError("model.run_failed", f"onnxruntime cannot run {m.file.name} on "
                         f"the {what}: {exc}", str(m.file),
                         "check the manifest's input size and the model's input shape") from exc


def _check_detector(m: Manifest, image: U8, conf: float, threads: int,
                    mc: ModelCheck) -> tuple[Detector, Boxes]:
    det = Detector(m, conf=conf, threads=threads)
    mapped = {n: str(o) for n, o in zip(det.names, det.ours, strict=True) if o}
    mc.info.update({"input": [det.width, det.height], "classes": len(det.names),
                    "class_map": mapped,
                    "unmapped": [n for n in det.names if n not in mapped]})
    if not mapped:
        raise ModelError("model.no_known_classes", f"none of the {len(det.names)} class names "
                         f"({', '.join(det.names[:6])}{', ...' if len(det.names) > 6 else ''}) "
                         "is one of ours or maps onto one", str(m.file.parent),
                         f'add a "class_map" to the manifest onto {", ".join(CLASSES)}')
    t0 = time.perf_counter()
    (boxes,) = _run("image", m, lambda: det([image]))
    mc.info["latency_ms"] = round(1000 * (time.perf_counter() - t0), 1)
    mc.info["layout"] = det.recognised
    mc.info["output_shape"] = [v if isinstance(v, int) else str(v)
                               for v in det.session.get_outputs()[0].shape or []]
    ours = boxes.name != ""
    found: dict[str, int] = {}
    for n in boxes.name[ours]:
        found[str(n)] = found.get(str(n), 0) + 1
    mc.info["boxes"] = int(ours.sum())
    mc.info["boxes_unmapped"] = int((~ours).sum())
    mc.info["found"] = dict(sorted(found.items()))
    return det, boxes


def _check_depth(m: Manifest, image: U8, threads: int, mc: ModelCheck) -> NDArray[np.float32]:
    dm = DepthModel(m, threads=threads)
    h, w = image.shape[:2]
    mc.info["input"] = list(dm.input_size(w, h))
    t0 = time.perf_counter()
    d = np.asarray(_run("image", m, lambda: dm(image)), dtype=np.float32)
    mc.info["latency_ms"] = round(1000 * (time.perf_counter() - t0), 1)
    ok = np.isfinite(d)
    mc.info["valid_fraction"] = round(float(ok.mean()), 4)
    if ok.any():
        q = np.percentile(d[ok], [1, 50, 99])
        mc.info["depth_m_p1_p50_p99"] = [round(float(v), 2) for v in q]
    return d


def draw(image: U8, found: Found) -> U8:
    """The image with its boxes (class colour, ``class score`` labels; model names that map
    to none of ours in grey, in brackets), and the depth map beside it as a colour map (near
    red, far blue; untrusted black) with a scale bar in metres."""
    out = image.copy()
    boxes, names = found.boxes, found.names or []
    k = max(1.0, min(image.shape[:2]) / 360)  # lines and labels grow with large photos
    font, thick = 0.4 * k, max(1, round(k))
    if boxes is not None:
        for i in np.argsort(boxes.score):  # best drawn last, on top
            b = np.round(boxes.xyxy[i]).astype(int)
            ours = str(boxes.name[i])
            k = int(boxes.cls[i])
            label = ours or (f"({names[k]})" if 0 <= k < len(names) else f"(class {k})")
            colour = CLASS_COLOURS.get(ours, UNMAPPED_COLOUR)
            cv2.rectangle(out, (int(b[0]), int(b[1])), (int(b[2]), int(b[3])), colour,
                          2 * thick if ours else thick)
            text = f"{label} {float(boxes.score[i]):.2f}"
            (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, font, thick)
            y = max(int(b[1]) - 3 * thick, th + 2)
            cv2.rectangle(out, (int(b[0]), y - th - 2), (int(b[0]) + tw + 2, y + 2), (0, 0, 0),
                          -1)
            cv2.putText(out, text, (int(b[0]) + 1, y), cv2.FONT_HERSHEY_SIMPLEX, font, colour,
                        thick, cv2.LINE_AA)
    if found.depth_m is None:
        return out
    return np.concatenate([out, depth_colour(found.depth_m, found.max_depth_m)], axis=1)


def depth_colour(depth: NDArray[np.float32], max_depth_m: float = 80.0) -> U8:
    """Depth (metres) as a TURBO colour map on a log scale from 0.5 m to ``max_depth_m``
    (near red, far blue), NaN black, with a labelled scale bar."""
    lo, hi = 0.5, max(max_depth_m, 1.0)
    d = np.nan_to_num(depth, nan=hi)
    t = np.clip((np.log(np.clip(d, lo, hi)) - np.log(lo)) / (np.log(hi) - np.log(lo)), 0, 1)
    img = cv2.applyColorMap(((1 - t) * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    img[~np.isfinite(depth)] = 0
    h, w = img.shape[:2]
    k = max(1.0, min(h, w) / 360)
    bar_w, bar_h, pad = max(min(w - 20, int(200 * k)), 10), int(8 * k), int(10 * k)
    ramp = np.linspace(0, 1, bar_w)
    bar = cv2.applyColorMap(((1 - ramp) * 255).astype(np.uint8)[None].repeat(bar_h, 0),
                            cv2.COLORMAP_TURBO)
    y0 = max(h - 3 * bar_h, 0)
    img[y0:y0 + bar_h, pad:pad + bar_w] = bar[: min(bar_h, h - y0)]
    for frac in (0.0, 0.5, 1.0):
        metres = lo * (hi / lo) ** frac
        x = pad + int(frac * (bar_w - 1))
        cv2.putText(img, f"{metres:.0f} m" if metres >= 1 else f"{metres:.1f} m",
                    (min(x, w - int(40 * k)), min(y0 + int(20 * k), h - 1)),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.35 * k, (255, 255, 255), max(1, round(k)),
                    cv2.LINE_AA)
    return np.asarray(img, dtype=np.uint8)
