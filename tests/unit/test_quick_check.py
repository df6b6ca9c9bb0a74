"""The upload's quick checks answer with the codes the worker's full validation would give
(``hdmap validate``): the manifest is checked as text first, entries are counted against the
same limit."""

from __future__ import annotations

import codecs
import io
import zipfile
from pathlib import Path

import pytest

from hdmap.bundle.fs import Limits
from hdmap.bundle.open import ReadOptions
from hdmap.bundle.validate import validate
from hdmap.errors import BundleError
from hdmap.service.ingest import quick_check
from tests.conftest import EXAMPLE

SID = "5b0c8f9e-6f0e-4a53-9c1e-2f6d7f3b1a01"


def _zip(manifest: bytes | None, extra: int = 0) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for p in sorted(EXAMPLE.rglob("*")):
            if p.is_file():
                name = p.relative_to(EXAMPLE).as_posix()
                z.writestr(name, manifest if name == "manifest.json" and manifest is not None
                           else p.read_bytes())
        for i in range(extra):
            z.writestr(f"junk/{i}", b"")
    return buf.getvalue()


def _codes(data: bytes, limits: Limits) -> list[str]:
    with pytest.raises(BundleError) as exc:
        quick_check(io.BytesIO(data), limits, SID)
    return [p.code for p in exc.value.problems]


@pytest.mark.parametrize(("manifest", "code"), [
    (b"", "bundle.empty_file"),
    (codecs.BOM_UTF16_LE + (EXAMPLE / "manifest.json").read_text().encode("utf-16-le"),
     "bundle.bad_encoding"),
    (b'{"a": 1}\x00', "bundle.bad_encoding"),
    (b"{", "manifest.invalid_json")])
def test_manifest_codes_match_validate(manifest: bytes, code: str, tmp_path: Path) -> None:
    data = _zip(manifest)
    assert code in _codes(data, Limits())
    (tmp_path / "b.zip").write_bytes(data)
    report, _ = validate(tmp_path / "b.zip")
    assert code in [p.code for p in report.problems]


def test_too_many_entries_is_the_validators_code_and_limit(tmp_path: Path) -> None:
    limits = Limits(max_entries=40)
    data = _zip(None, extra=40)
    assert _codes(data, limits) == ["zip.too_many_entries"]
    (tmp_path / "b.zip").write_bytes(data)
    report, _ = validate(tmp_path / "b.zip", ReadOptions(limits=limits))
    assert "zip.too_many_entries" in [p.code for p in report.problems]
    assert quick_check(io.BytesIO(_zip(None, extra=10)), limits, SID)  # 34 entries: passes


def test_the_example_passes() -> None:
    doc = quick_check(io.BytesIO(_zip(None)), Limits(), SID)
    assert doc["session_id"] == SID
