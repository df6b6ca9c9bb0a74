"""The JSON parts of a bundle (``manifest.json``, ``intrinsics.json``) and their schemas."""

from __future__ import annotations

import json
from functools import cache
from importlib import resources
from typing import Any

import jsonschema

from hdmap.bundle.model import Intrinsics
from hdmap.errors import BundleError, Problem

FORMAT_NAME = "hdmap-bundle"
SUPPORTED_VERSIONS = (1,)


@cache
def schema(name: str) -> dict[str, Any]:
    """The JSON Schema ``name`` (``manifest`` or ``intrinsics``) shipped with the package."""
    text = resources.files("hdmap.bundle").joinpath(f"schemas/{name}.schema.json").read_text()
    loaded: dict[str, Any] = json.loads(text)
    return loaded


def parse_json(data: bytes, file: str, kind: str) -> dict[str, Any]:
    """Parse and schema-check one JSON part; raises :class:`BundleError` listing every fault."""
    try:
        doc = json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise BundleError(Problem(f"{kind}.invalid_json", f"not valid JSON ({exc})", file=file,
                                  hint="write UTF-8 JSON")) from exc
    if not isinstance(doc, dict):
        raise BundleError(Problem(f"{kind}.schema", "must be a JSON object", file=file))
    if kind == "manifest":
        _check_format(doc, file)
    validator = jsonschema.Draft202012Validator(schema(kind))
    errors = sorted(validator.iter_errors(doc), key=lambda e: list(e.absolute_path))
    if errors:
        raise BundleError([
            Problem(f"{kind}.schema", f"{'/'.join(map(str, e.absolute_path)) or '(root)'}: "
                    f"{e.message}", file=file,
                    hint=f"see src/hdmap/bundle/schemas/{kind}.schema.json")
            for e in errors])
    return doc


def _check_format(doc: dict[str, Any], file: str) -> None:
    if doc.get("format") != FORMAT_NAME:
        raise BundleError(Problem(
            "manifest.unknown_format", f"format is {doc.get('format')!r}, not {FORMAT_NAME!r}",
            file=file, hint=f'set "format": "{FORMAT_NAME}"'))
    version = doc.get("format_version")
    if version not in SUPPORTED_VERSIONS:
        raise BundleError(Problem(
            "manifest.unknown_version", f"format_version {version!r} is not supported "
            f"(supported: {', '.join(map(str, SUPPORTED_VERSIONS))})", file=file,
            hint="upgrade hdmap, or export the bundle as format v1"))


def intrinsics_from_json(doc: dict[str, Any]) -> Intrinsics:
    dist = doc["distortion"]
    return Intrinsics(
        width=int(doc["width"]), height=int(doc["height"]), fx=float(doc["fx"]),
        fy=float(doc["fy"]), cx=float(doc["cx"]), cy=float(doc["cy"]),
        distortion_model=dist["model"], distortion=tuple(float(c) for c in dist["coefficients"]),
    )
