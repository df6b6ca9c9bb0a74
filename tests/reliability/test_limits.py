"""The limits that the corpus cannot reach at their defaults (50,000 files, 128 MiB per text
file ...), checked with small limits, and the guards' pieces against independent answers."""

from __future__ import annotations

import codecs
import json
import shutil
import struct
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest

from hdmap.bundle.fs import Limits, zip_entry_count
from hdmap.bundle.images import image_header_size
from hdmap.bundle.open import ReadOptions
from hdmap.bundle.textcheck import checked_text, shown
from hdmap.bundle.validate import validate
from hdmap.errors import BundleError
from tests.reliability.corpus import EXAMPLE, RawEntry, png_bomb, raw_zip


def _codes(path: Path, **limits: int) -> set[str]:
    report, _ = validate(path, ReadOptions(limits=Limits(**limits)))
    assert not report.ok
    return {p.code for p in report.problems}


def test_too_many_files_in_a_directory(bundle: Path) -> None:
    assert "bundle.too_many_files" in _codes(bundle, max_entries=10)


def test_too_many_entries_in_a_zip_written_by_zipfile(bundle: Path, tmp_path: Path) -> None:
    out = tmp_path / "b.zip"
    with zipfile.ZipFile(out, "w") as z:
        for p in sorted(bundle.rglob("*")):
            z.write(p, p.relative_to(bundle).as_posix())
    assert zip_entry_count(out) == len(list(bundle.rglob("*")))
    assert "zip.too_many_entries" in _codes(out, max_entries=10)


def test_zip64_entry_count_read_from_the_end_record(tmp_path: Path) -> None:
    out = raw_zip(tmp_path / "z.zip", [RawEntry(f"{i}".encode(), b"", 0, 0)
                                       for i in range(70_000)])
    assert zip_entry_count(out) == 70_000
    with zipfile.ZipFile(out) as z:  # the standard library agrees
        assert len(z.infolist()) == 70_000


def test_text_file_size_and_line_limits(bundle: Path) -> None:
    assert "bundle.file_too_large" in _codes(bundle, max_text_bytes=1000)
    assert "bundle.line_too_long" in _codes(bundle, max_line_bytes=20)


def test_image_pixel_limit(bundle: Path) -> None:
    assert "frames.image_too_large" in _codes(bundle, max_image_pixels=160 * 120 - 1)


def test_header_sizes_match_the_decoder() -> None:
    img = np.zeros((37, 53, 3), np.uint8)
    for ext in (".png", ".jpg"):
        ok, buf = cv2.imencode(ext, img)
        assert ok and image_header_size(buf.tobytes()) == (53, 37)
    photo = (EXAMPLE.parents[2].parent / "shared" / "data" / "real" / "phone-photos"
             / "berlin-01.jpg").read_bytes()
    decoded = cv2.imdecode(np.frombuffer(photo, np.uint8), cv2.IMREAD_COLOR)
    assert image_header_size(photo) == (decoded.shape[1], decoded.shape[0])
    small = png_bomb(640, 480)  # the bomb generator writes a PNG the decoder reads
    decoded = cv2.imdecode(np.frombuffer(small, np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == (480, 640, 3) and image_header_size(small) == (640, 480)


@pytest.mark.parametrize(("data", "code"), [
    (b"", "bundle.empty_file"),
    (codecs.BOM_UTF16_LE + "a,b\n".encode("utf-16-le"), "bundle.bad_encoding"),
    ("a,b\n".encode("utf-16-be"), "bundle.bad_encoding"),
    (b"a,b\n\xff\xfe\n", "bundle.bad_encoding"),
    (b"a,b\n1,\xe2\x82", "bundle.bad_encoding"),  # UTF-8 cut in the middle of a character
    (b"a" * 70_000, "bundle.line_too_long"),
    (b"a,b\n" + b"1" * 70_000 + b"\n", "bundle.line_too_long"),
])
def test_checked_text_refuses(data: bytes, code: str) -> None:
    with pytest.raises(BundleError) as e:
        checked_text(data, "f.csv")
    assert e.value.code == code


def test_checked_text_accepts_bom_and_mixed_endings() -> None:
    assert checked_text(codecs.BOM_UTF8 + b"a,b\r\n1,2\n3,4\r5,6", "f.csv") == (
        b"a,b\r\n1,2\n3,4\r5,6")
    long_ok = b"\n".join([b"x" * 60_000] * 600)  # 36 MB in 60 KB lines spans chunks
    assert checked_text(long_ok, "f.csv") is long_ok


def test_shown_escapes_and_caps() -> None:
    assert shown("\x1b[31mred\u202e") == "\\x1b[31mred\\u202e"
    out = shown("x" * 10_000)
    assert len(out) < 260 and out.endswith("(9800 more characters)")


def test_problems_survive_json(bundle: Path, tmp_path: Path) -> None:
    """A case with escape codes: the report's JSON round-trips and holds no raw ESC."""
    b = tmp_path / "esc"
    shutil.copytree(bundle, b)
    (b / "\x1b[2Jx.txt").write_text("x")
    report, _ = validate(b)
    text = json.dumps(report.to_dict())
    assert "\x1b" not in json.loads(text)["problems"][0]["file"]


def test_struct_of_raw_zip_is_what_zipfile_reads(tmp_path: Path) -> None:
    out = raw_zip(tmp_path / "r.zip", [RawEntry(b"a.txt", b"hello", 5, 0x3610A686)])
    with zipfile.ZipFile(out) as z:
        assert z.read("a.txt") == b"hello"
    assert struct.unpack("<I", out.read_bytes()[:4])[0] == 0x04034B50


def test_gnsslogger_log_limit(tmp_path: Path) -> None:
    from tests.reliability.corpus import PIXEL6

    log = tmp_path / "log.txt"
    shutil.copy(PIXEL6, log)
    assert "bundle.file_too_large" in _codes(log, max_log_bytes=1000)
