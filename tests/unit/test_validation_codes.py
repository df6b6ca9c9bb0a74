"""One tiny malformed bundle per validation code; each asserts its code is reported."""

from __future__ import annotations

import os
import shutil
import stat
import zipfile
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from hdmap.bundle.fs import Limits
from hdmap.bundle.open import ReadOptions
from hdmap.bundle.validate import validate
from tests.helpers import drop_rows, edit_csv, edit_json

Mutation = Callable[[Path], Path]


def _rm(name: str) -> Mutation:
    def f(b: Path) -> Path:
        (b / name).unlink()
        return b
    return f


def _csv(file: str, row: int, column: str, value: str) -> Mutation:
    def f(b: Path) -> Path:
        edit_csv(b / file, row, column, value)
        return b
    return f


def _json(file: str, **changes: object) -> Mutation:
    def f(b: Path) -> Path:
        edit_json(b / file, **changes)
        return b
    return f


def _write(name: str, data: bytes) -> Mutation:
    def f(b: Path) -> Path:
        (b / name).write_bytes(data)
        return b
    return f


def _gnss_header(b: Path) -> Path:
    p = b / "gnss.csv"
    p.write_text(p.read_text().replace("lat_deg", "latitude", 1))
    return b


def _gnss_in_radians(b: Path) -> Path:
    import math

    p = b / "gnss.csv"
    lines = p.read_text().splitlines()
    out = [lines[0]]
    for line in lines[1:]:
        c = line.split(",")
        c[1], c[2] = (f"{math.radians(float(c[1])):.9f}", f"{math.radians(float(c[2])):.9f}")
        out.append(",".join(c))
    p.write_text("\n".join(out) + "\n")
    return b


def _one_fix(b: Path) -> Path:
    drop_rows(b / "gnss.csv", range(1, 1000))
    return b


def _gnss_gap(b: Path) -> Path:
    drop_rows(b / "gnss.csv", range(10, 58))  # 2.4 s without a fix, frames inside
    return b


def _shift_frames(b: Path) -> Path:
    p = b / "frames.csv"
    lines = p.read_text().splitlines()
    out = [lines[0]] + [f"{int(t) + 60_000_000_000},{f}" for t, f in
                        (line.split(",") for line in lines[1:])]
    p.write_text("\n".join(out) + "\n")
    return b


def _small_image(b: Path) -> Path:
    _ok, buf = cv2.imencode(".png", np.zeros((100, 100, 3), np.uint8))
    (b / "frames" / "000004.png").write_bytes(buf.tobytes())
    return b


def _zip_of(b: Path, extra: Callable[[zipfile.ZipFile], None] | None = None) -> Path:
    out = b.parent / "bundle.zip"
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        for p in sorted(b.rglob("*")):
            if p.is_file():
                z.write(p, p.relative_to(b).as_posix())
        if extra:
            extra(z)
    return out


def _zip_unsafe(b: Path) -> Path:
    return _zip_of(b, lambda z: z.writestr("../evil.txt", "x"))


def _zip_link(b: Path) -> Path:
    def add(z: zipfile.ZipFile) -> None:
        info = zipfile.ZipInfo("frames/link.png")
        info.external_attr = (stat.S_IFLNK | 0o777) << 16
        z.writestr(info, "/etc/passwd")
    return _zip_of(b, add)


def _zip_bomb(b: Path) -> Path:
    return _zip_of(b, lambda z: z.writestr("frames/zeros.png", b"\0" * 20_000_000))


def _zip_plain(b: Path) -> Path:
    return _zip_of(b)


def _bad_zip(b: Path) -> Path:
    out = b.parent / "broken.zip"
    out.write_bytes(b"PK\x03\x04 this is not really a zip")
    return out


def _video(b: Path, junk: bool = False, extra_index: bool = False) -> Path:
    from hdmap.bundle.writer import write_video

    frames = sorted((b / "frames").glob("*.png"))
    imgs = [cv2.imread(str(p)) for p in frames]
    t = np.array([int(line.split(",")[0]) for line in
                  (b / "frames.csv").read_text().splitlines()[1:]], dtype=np.int64)
    shutil.rmtree(b / "frames")
    write_video(b, t, imgs, fps=5.0)
    if junk:
        (b / "video.mp4").write_bytes(b"not a video")
    if extra_index:
        edit_csv(b / "frames.csv", len(t) - 1, "frame_index", "500")
    return b


def _not_a_bundle(b: Path) -> Path:
    p = b.parent / "notes.txt"
    p.write_text("hello\n")
    return p


CASES: list[tuple[str, Mutation, ReadOptions | None]] = [
    ("bundle.not_found", lambda b: b / "nope", None),
    ("bundle.not_a_bundle", _not_a_bundle, None),
    ("bundle.missing_file", _rm("manifest.json"), None),
    ("bundle.missing_file", _rm("intrinsics.json"), None),
    ("bundle.missing_file", _rm("gnss.csv"), None),
    ("bundle.missing_file", _rm("frames/000003.png"), None),
    ("bundle.unknown_file", _write("notes.txt", b"hi"), None),
    ("bundle.too_large", lambda b: b, ReadOptions(limits=Limits(max_bundle_bytes=1000))),
    ("manifest.invalid_json", _write("manifest.json", b"{"), None),
    ("manifest.unknown_format", _json("manifest.json", format="something-else"), None),
    ("manifest.unknown_version", _json("manifest.json", format_version=9), None),
    ("manifest.schema", _json("manifest.json", session_id="not-a-uuid"), None),
    ("manifest.schema", _json("manifest.json", camera__mount="sideways"), None),
    ("intrinsics.invalid_json", _write("intrinsics.json", b"[1,"), None),
    ("intrinsics.schema", _json("intrinsics.json", fx=-1), None),
    ("intrinsics.inconsistent", _json("intrinsics.json", cx=1000.0), None),
    ("csv.bad_header", _gnss_header, None),
    ("csv.bad_value", _csv("gnss.csv", 5, "lat_deg", "abc"), None),
    ("csv.bad_value", _csv("gnss.csv", 5, "t_ns", "12.5e3"), None),
    ("csv.non_finite", _csv("gnss.csv", 5, "lat_deg", "inf"), None),
    ("csv.non_finite", _csv("orientation.csv", 3, "qw", "nan"), None),
    ("gnss.lat_out_of_range", _csv("gnss.csv", 5, "lat_deg", "95.0"), None),
    ("gnss.lon_out_of_range", _csv("gnss.csv", 5, "lon_deg", "-200.0"), None),
    ("gnss.duplicate_time", _csv("gnss.csv", 6, "t_ns", "1780000000250000000"), None),
    ("gnss.non_monotonic_time", _csv("gnss.csv", 6, "t_ns", "1780000000100000000"), None),
    ("orientation.non_monotonic_time", _csv("orientation.csv", 9, "t_ns", "1780000000000000001"),
     None),
    ("frames.duplicate_time", _csv("frames.csv", 2, "t_ns", "1780000000300000000"), None),
    ("gnss.gap", _gnss_gap, None),
    ("gnss.not_degrees", _gnss_in_radians, None),
    ("gnss.too_few_fixes", _one_fix, None),
    ("frames.outside_gnss_span", _shift_frames, None),
    ("frames.unreadable_image", _write("frames/000002.png", b"\x89PNG broken"), None),
    ("frames.wrong_size", _small_image, None),
    ("orientation.bad_quaternion", _csv("orientation.csv", 4, "qw", "2.0"), None),
    ("zip.bad_zip", _bad_zip, None),
    ("zip.unsafe_path", _zip_unsafe, None),
    ("zip.link", _zip_link, None),
    ("zip.bomb_ratio", _zip_bomb, None),
    ("zip.too_large", _zip_plain, ReadOptions(limits=Limits(max_uncompressed_bytes=10_000))),
    ("frames.video_unreadable", lambda b: _video(b, junk=True), None),
    ("frames.video_frame_missing", lambda b: _video(b, extra_index=True), None),
]


@pytest.mark.parametrize(("code", "mutate", "options"), CASES,
                         ids=[f"{c[0]}-{i}" for i, c in enumerate(CASES)])
def test_each_code_is_reported(bundle: Path, code: str, mutate: Mutation,
                               options: ReadOptions | None) -> None:
    target = mutate(bundle)
    report, _ = validate(target, options)
    codes = [p.code for p in report.problems if p.severity == "error"]
    assert code in codes, report.problems
    assert not report.ok
    for p in report.problems:
        assert p.message and p.code.count(".") == 1


def test_untouched_example_is_valid(bundle: Path) -> None:
    report, session = validate(bundle)
    assert report.ok, report.problems
    assert session is not None and report.summary["frames"] == 15
    assert report.summary["gnss_rate_hz"] == pytest.approx(20.0)


@pytest.mark.parametrize("make", [_zip_plain, lambda b: _video(b)], ids=["zip", "video"])
def test_zip_and_video_bundles_are_valid(bundle: Path, make: Mutation) -> None:
    target = make(bundle)
    report, session = validate(target)
    assert report.ok, report.problems
    assert session is not None and session.frames is not None
    img = session.frames.image(3)
    assert img.shape == (120, 160, 3)


def test_zip_with_top_folder_is_read(bundle: Path, tmp_path: Path) -> None:
    out = tmp_path / "wrapped.zip"
    with zipfile.ZipFile(out, "w") as z:
        for p in sorted(bundle.rglob("*")):
            if p.is_file():
                z.write(p, "session/" + p.relative_to(bundle).as_posix())
    report, _ = validate(out)
    assert report.ok, report.problems


def test_unsafe_zip_extracts_nothing(bundle: Path, tmp_path: Path) -> None:
    target = _zip_unsafe(bundle)
    before = set(os.listdir(tmp_path))
    validate(target)
    assert set(os.listdir(tmp_path)) == before
    assert not (tmp_path.parent / "evil.txt").exists()


def test_problems_name_file_and_row(bundle: Path) -> None:
    edit_csv(bundle / "gnss.csv", 5, "lat_deg", "abc")
    report, _ = validate(bundle)
    p = next(p for p in report.problems if p.code == "csv.bad_value")
    assert p.file == "gnss.csv" and p.row == 7 and p.hint


def test_all_problems_listed_at_once(bundle: Path) -> None:
    edit_csv(bundle / "gnss.csv", 5, "lat_deg", "95.0")
    edit_csv(bundle / "orientation.csv", 4, "qw", "2.0")
    (bundle / "notes.txt").write_text("x")
    codes = {p.code for p in validate(bundle)[0].problems}
    assert {"gnss.lat_out_of_range", "orientation.bad_quaternion", "bundle.unknown_file"} <= codes


def test_validate_does_not_modify_bundle(bundle: Path) -> None:
    edit_csv(bundle / "gnss.csv", 5, "lat_deg", "95.0")
    before = {p: p.read_bytes() for p in bundle.rglob("*") if p.is_file()}
    validate(bundle)
    after = {p: p.read_bytes() for p in bundle.rglob("*") if p.is_file()}
    assert before == after
