"""Export trained checkpoints to ONNX with manifests (the reference models in ``models/``).

Usage: python scripts/export_onnx.py --detector CKPT --depth CKPT [--out models]
       [--detector-recipe CMD ...] [--depth-recipe CMD ...] [--detector-version V]
       [--depth-version V] [--detector-size WxH] [--detector-licence TEXT]
The detector's ONNX output is YOLOv5's classic layout [B, N, 5 + nc]; metadata carries
``names``, ``stride`` and ``imgsz`` as Ultralytics does. The depth model outputs [B, 1, H, W]
metres. Each manifest records the sha256 of its model file and, when given, the commands
that made it (``training.recipe``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import onnx
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hdmap.mapping.types import CLASSES
from hdmap.perception.manifest import write_manifest
from training.nets import CrfDepth, YoloS

LICENCE = "MIT (hdmap); trained on hdmap's simulator only"


def export_detector(ckpt: Path, out_dir: Path, recipe: list[str], version: str,
                    size: tuple[int, int] | None = None, licence: str = LICENCE) -> Path:
    c = torch.load(ckpt, map_location="cpu")
    w, h = size or c["size"]  # the network is fully convolutional: any multiple of 32
    m = YoloS(len(CLASSES))
    m.load_state_dict(c["state_dict"])
    m.eval()
    m.export_decode = True
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "model.onnx"
    torch.onnx.export(m, torch.zeros(1, 3, h, w), str(path), opset_version=17,
                      input_names=["images"], output_names=["output0"],
                      dynamic_axes={"images": {0: "batch"}, "output0": {0: "batch"}},
                      dynamo=False)
    model = onnx.load(str(path))
    onnx.helper.set_model_props(model, {"names": str(dict(enumerate(CLASSES))),
                                        "stride": "32", "imgsz": str([h, w])})
    onnx.save(model, str(path))
    write_manifest(out_dir / "manifest.json", path, name="hdmap-det-s", version=version,
                   task="detect", input={"width": w, "height": h},
                   class_names=list(CLASSES), layout="v5", licence=licence,
                   training={"seed": c["seed"], "steps": c["steps"],
                             "script": "scripts/train_detector.py",
                             **({"recipe": recipe} if recipe else {})})
    return path


def export_depth(ckpt: Path, out_dir: Path, recipe: list[str], version: str) -> Path:
    c = torch.load(ckpt, map_location="cpu")
    w, h = c["size"]
    m = CrfDepth(c["max_depth"])
    m.load_state_dict(c["state_dict"])
    m.eval()
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "model.onnx"
    torch.onnx.export(m, torch.zeros(1, 3, h, w), str(path), opset_version=17,
                      input_names=["image"], output_names=["depth"], dynamo=False)
    write_manifest(out_dir / "manifest.json", path, name="hdmap-depth-s", version=version,
                   task="depth", input={"width": w, "height": h, "multiple": 32},
                   normalization={"scale": "0-1", "mean": [0, 0, 0], "std": [1, 1, 1],
                                  "color": "rgb"},
                   min_depth_m=0.2, max_depth_m=80.0, licence=LICENCE,
                   training={"seed": c["seed"], "steps": c["steps"],
                             "script": "scripts/train_depth.py",
                             **({"recipe": recipe} if recipe else {})})
    return path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--detector", type=Path)
    ap.add_argument("--depth", type=Path)
    ap.add_argument("--out", type=Path, default=Path("models"))
    ap.add_argument("--detector-recipe", action="append", default=[], metavar="CMD",
                    help="a command that made the detector (repeat, in order)")
    ap.add_argument("--depth-recipe", action="append", default=[], metavar="CMD",
                    help="a command that made the depth model (repeat, in order)")
    ap.add_argument("--detector-version", default="1", help="the manifest's version")
    ap.add_argument("--depth-version", default="1", help="the manifest's version")
    ap.add_argument("--detector-size", help="export the detector at this WxH input instead "
                    "of the size it trained at last (e.g. 640x384 after a 512x288 fine-tune)")
    ap.add_argument("--detector-licence", default=LICENCE,
                    help="the detector manifest's licence line (name the data it saw)")
    a = ap.parse_args()
    det_size = tuple(int(v) for v in a.detector_size.split("x")) if a.detector_size else None
    for kind, ckpt, fn, recipe, version in (
            ("detector", a.detector, export_detector, a.detector_recipe, a.detector_version),
            ("depth", a.depth, export_depth, a.depth_recipe, a.depth_version)):
        if ckpt is not None:
            out_dir = a.out / ("hdmap-det-s" if kind == "detector" else "hdmap-depth-s")
            p = (export_detector(ckpt, out_dir, recipe, version, det_size,  # type: ignore[arg-type]
                                 a.detector_licence)
                 if kind == "detector" else fn(ckpt, out_dir, recipe, version))
            print(f"{kind}: {p} ({p.stat().st_size / 1e6:.1f} MB)")


if __name__ == "__main__":
    main()
