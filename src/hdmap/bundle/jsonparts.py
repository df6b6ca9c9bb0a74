"""The JSON parts of a bundle (``manifest.json``, ``intrinsics.json``) and their schemas."""

from __future__ import annotations

import json
import math
import re
from datetime import datetime
from functools import cache
from importlib import resources
from typing import Any

import jsonschema

from hdmap.bundle.model import Intrinsics
from hdmap.bundle.textcheck import quoted, shown
from hdmap.errors import BundleError, Problem

FORMAT_NAME = "hdmap-bundle"
SUPPORTED_VERSIONS = (1,)
MAX_JSON_BYTES = 1024 * 1024  # a manifest is about 1 KB
MAX_DEPTH = 16  # the schemas nest 4 deep
PLAUSIBLE_YEARS = (2000, 2100)  # recordings outside these years are clock errors
_OPENERS = re.compile(r"[\[{](?:\s*[\[{]){" + str(MAX_DEPTH) + "}")
_NUMBER_DIGITS = 40  # an integer or fraction longer than this is not a sensor value


class _JsonFaultError(ValueError):
    """Raised from the parser's hooks: duplicate key, NaN, infinity, absurd number."""

    def __init__(self, message: str, code: str = "invalid_json") -> None:
        super().__init__(message)
        self.code = code


@cache
def schema(name: str) -> dict[str, Any]:
    """The JSON Schema ``name`` (``manifest`` or ``intrinsics``) shipped with the package."""
    text = resources.files("hdmap.bundle").joinpath(f"schemas/{name}.schema.json").read_text()
    loaded: dict[str, Any] = json.loads(text)
    return loaded


def _pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _JsonFaultError(f"key {quoted(key)} appears twice in one object", "duplicate_key")
        out[key] = value
    return out


def _constant(name: str) -> Any:
    raise _JsonFaultError(f"{name} is not a JSON number; write a finite number")


def _float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise _JsonFaultError(f"number {quoted(text, 40)} is out of range (not a finite double)")
    return value


def _int(text: str) -> int:
    if len(text.lstrip("-")) > _NUMBER_DIGITS:
        raise _JsonFaultError(f"integer with {len(text)} digits is out of range")
    return int(text)


def _depth(doc: Any) -> int:
    """How deep ``doc`` nests (iteratively, so any depth is measured without recursion)."""
    deepest = 0
    stack: list[tuple[Any, int]] = [(doc, 1)]
    while stack:
        node, d = stack.pop()
        deepest = max(deepest, d)
        if d > MAX_DEPTH:
            break
        children = node.values() if isinstance(node, dict) else node if isinstance(
            node, list) else ()
        stack.extend((c, d + 1) for c in children if isinstance(c, dict | list))
    return deepest


def load_json(data: bytes, file: str, kind: str) -> Any:
    """Strict JSON: UTF-8, at most 1 MiB, no duplicate keys, no NaN or infinity, numbers that
    fit a double, nesting at most :data:`MAX_DEPTH`. Raises ``<kind>.invalid_json`` (or
    ``<kind>.duplicate_key``)."""
    def invalid(msg: str, code: str = "invalid_json") -> BundleError:
        return BundleError(Problem(f"{kind}.{code}", msg, file=file,
                                   hint="write UTF-8 JSON as docs/bundle-format.md shows"))

    if len(data) > MAX_JSON_BYTES:
        raise invalid(f"file is {len(data)} bytes, over the limit of {MAX_JSON_BYTES}")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise invalid(f"not UTF-8 text (bytes at offset {exc.start})") from exc
    # cheap bound before the recursive parser: at most this many openers in a row
    if _OPENERS.search(text):
        raise invalid(f"nested deeper than {MAX_DEPTH} levels")
    try:
        doc = json.loads(text, object_pairs_hook=_pairs, parse_constant=_constant,
                         parse_float=_float, parse_int=_int)
    except _JsonFaultError as exc:
        raise invalid(str(exc), exc.code) from exc
    except json.JSONDecodeError as exc:
        raise invalid(f"not valid JSON ({shown(exc.msg)} at line {exc.lineno} column "
                      f"{exc.colno})") from exc
    except (RecursionError, ValueError) as exc:
        raise invalid(f"not valid JSON ({shown(exc)})") from exc
    if _depth(doc) > MAX_DEPTH:
        raise invalid(f"nested deeper than {MAX_DEPTH} levels")
    return doc


def parse_json(data: bytes, file: str, kind: str) -> dict[str, Any]:
    """Parse and schema-check one JSON part; raises :class:`BundleError` listing every fault."""
    doc = load_json(data, file, kind)
    if not isinstance(doc, dict):
        raise BundleError(Problem(f"{kind}.schema", "must be a JSON object", file=file,
                                  hint=f"see src/hdmap/bundle/schemas/{kind}.schema.json"))
    if kind == "manifest":
        _check_format(doc, file)
    validator = jsonschema.Draft202012Validator(schema(kind))
    errors = sorted(validator.iter_errors(doc), key=lambda e: [str(p) for p in e.absolute_path])
    if errors:
        raise BundleError([
            Problem(f"{kind}.schema", f"{shown('/'.join(map(str, e.absolute_path)) or '(root)')}"
                    f": {shown(e.message)}", file=file,
                    hint=f"see src/hdmap/bundle/schemas/{kind}.schema.json")
            for e in errors[:50]])
    if kind == "manifest":
        _check_start_time(doc, file)
    return doc


def _check_start_time(doc: dict[str, Any], file: str) -> None:
    text = str(doc["start_time_utc"])
    try:
        when = datetime.strptime(text[:19], "%Y-%m-%dT%H:%M:%S")
    except ValueError as exc:
        raise BundleError(Problem(
            "manifest.bad_time", f"start_time_utc {quoted(text)} is not a real date and time",
            file=file, hint="write the UTC start as YYYY-MM-DDTHH:MM:SSZ")) from exc
    lo, hi = PLAUSIBLE_YEARS
    if not lo <= when.year < hi:
        raise BundleError(Problem(
            "manifest.bad_time", f"start_time_utc {quoted(text)} is outside {lo}..{hi}",
            file=file, hint="the phone's clock was wrong; set it and record again"))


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
