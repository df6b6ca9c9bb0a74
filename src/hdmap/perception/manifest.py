"""The model manifest: a JSON file beside each ``.onnx`` saying what the model is, how to feed
it and how to read it, with the sha256 of the model file (checked on load)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from hdmap.errors import ConfigError, Problem
from hdmap.hashing import sha256_of
from hdmap.mapping.types import CLASSES


class ModelError(ConfigError):
    """A model or manifest that cannot be used (a configuration problem, never retried)."""

    def __init__(self, code: str, message: str, file: str = "", hint: str = "") -> None:
        self.problem = Problem(code, message, file=file, hint=hint)
        super().__init__(code, str(self.problem))


@dataclass(frozen=True, slots=True)
class Normalization:
    """Pixel scaling: ``scale`` "0-1" (divide by 255) or "0-255"; then (x - mean) / std per
    channel (ImageNet: mean (0.485, 0.456, 0.406), std (0.229, 0.224, 0.225) on 0-1)."""

    scale: Literal["0-1", "0-255"] = "0-1"
    mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    std: tuple[float, float, float] = (1.0, 1.0, 1.0)
    color: Literal["rgb", "bgr"] = "rgb"


@dataclass(frozen=True, slots=True)
class Manifest:
    name: str
    version: str
    task: Literal["detect", "depth"]
    file: Path
    sha256: str
    input_width: int | None = None  # None: taken from the model (dynamic: the image's)
    input_height: int | None = None
    multiple: int = 32  # dynamic inputs are rounded to this
    input_layout: Literal["nchw", "nhwc"] = "nchw"
    input_resize: Literal["letterbox", "stretch"] = "letterbox"  # stretch: no aspect kept
    normalization: Normalization = field(default_factory=Normalization)
    class_names: tuple[str, ...] = ()  # the model's own names, by index
    class_map: dict[str, str] = field(default_factory=dict)  # model name -> our class
    min_depth_m: float = 0.2
    max_depth_m: float = 80.0
    licence: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def our_class(self, model_name: str) -> str | None:
        name = self.class_map.get(model_name, model_name)
        return name if name in CLASSES else None


def load_manifest(path: Path, check: bool = True) -> Manifest:
    """Read ``path`` (JSON); the model file is ``file`` relative to it. With ``check`` the
    model's sha256 must match."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ModelError("model.manifest_unreadable", f"cannot read the manifest: {exc}",
                         str(path), "write the manifest as JSON beside the .onnx") from exc
    missing = [k for k in ("name", "version", "task", "file", "sha256") if k not in doc]
    if missing:
        raise ModelError("model.manifest_incomplete", f"manifest lacks {', '.join(missing)}",
                         str(path), "see docs/perception.md for the fields")
    if doc["task"] not in ("detect", "depth"):
        raise ModelError("model.bad_task", f"task {doc['task']!r} is neither detect nor depth",
                         str(path))
    model = (path.parent / doc["file"]).resolve()
    if not model.exists():
        raise ModelError("model.missing_file", f"model file {model} is missing", str(path))
    if check and sha256_of(model) != doc["sha256"]:
        raise ModelError("model.sha256_mismatch", f"{model.name} does not match the manifest's "
                         "sha256: the file is corrupt or not the model the manifest describes",
                         str(path), "re-export the model or update the manifest's sha256")
    inp = doc.get("input", {})
    norm = doc.get("normalization", {})
    cmap = dict(doc.get("class_map", {}))
    bad = sorted(v for v in cmap.values() if v not in CLASSES)
    if bad:
        raise ModelError("model.bad_class_map", f"class_map maps to {bad}, not our classes",
                         str(path), f"use one of {', '.join(CLASSES)}")
    return Manifest(
        name=doc["name"], version=str(doc["version"]), task=doc["task"], file=model,
        sha256=doc["sha256"], input_width=inp.get("width"), input_height=inp.get("height"),
        multiple=int(inp.get("multiple", 32)),
        input_layout=_choice(inp, "layout", ("nchw", "nhwc"), path),
        input_resize=_choice(inp, "resize", ("letterbox", "stretch"), path),
        normalization=Normalization(norm.get("scale", "0-1"),
                                    tuple(norm.get("mean", (0.0, 0.0, 0.0))),
                                    tuple(norm.get("std", (1.0, 1.0, 1.0))),
                                    norm.get("color", "rgb")),
        class_names=tuple(doc.get("class_names", ())), class_map=cmap,
        min_depth_m=float(doc.get("min_depth_m", 0.2)),
        max_depth_m=float(doc.get("max_depth_m", 80.0)), licence=doc.get("licence", ""),
        extra={k: v for k, v in doc.items() if k not in {
            "name", "version", "task", "file", "sha256", "input", "normalization",
            "class_names", "class_map", "min_depth_m", "max_depth_m", "licence"}})


def _choice(inp: dict[str, Any], key: str, allowed: tuple[str, ...], path: Path) -> Any:
    value = inp.get(key, allowed[0])
    if value not in allowed:
        raise ModelError("model.bad_input", f"input.{key} is {value!r}", str(path),
                         f"use one of {', '.join(allowed)}")
    return value


def write_manifest(path: Path, model: Path, **fields: Any) -> dict[str, Any]:
    """Write a manifest for ``model`` (its sha256 computed here)."""
    doc = {"file": model.name, "sha256": sha256_of(model), **fields}
    path.write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n")
    return doc
