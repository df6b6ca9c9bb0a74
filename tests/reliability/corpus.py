"""A corpus of malformed bundles and logs, each with the stable code it must be refused with.

``make_corpus(out_dir)`` writes every case under ``out_dir`` and returns them; each must be
rejected (``hdmap validate`` exit 1, an HTTP 4xx) with ``expected_code`` among its problems,
no traceback, under a minute and 1 GB. ``make_accepted(out_dir)`` writes variants that must
be *accepted* (mixed line endings, a UTF-8 BOM, a damaged optional value in a phone log ...),
each with the warning code it should carry (or ``""`` for none).

Everything is built from copies of ``tests/data/example_bundle`` and the real logs in
``../shared/data/real`` (never edited in place) plus small synthetic Sensor Logger exports.
The default corpus takes a few seconds; ``big=True`` (or ``HDMAP_BIG_CORPUS=1``) adds one-line
CSVs of 100 MB (refused by its line length) and 200 MB (refused by its size, over 128 MiB).

``Case.upload`` is False for cases that only exist on a file system (a FIFO, a device, a
symbolic link out of a directory, a sparse 9 GiB file): they cannot be sent as an upload.
Directory cases are directories; the HTTP caller zips them (``zip_dir``) to send them.
"""

from __future__ import annotations

import bz2
import codecs
import json
import os
import shutil
import stat
import struct
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "tests" / "data" / "example_bundle"
REAL = REPO.parent / "shared" / "data" / "real"
PIXEL6 = REAL / "gnsslogger" / "pixel6.txt"
ALL_SENSORS = REAL / "gnsslogger" / "all_sensors.txt"
ESC = "\x1b[31m\x1b]0;owned\x07"  # a colour change and a window-title escape


@dataclass(frozen=True, slots=True)
class Case:
    """One input: where it is, and the stable code it must be answered with."""

    name: str
    path: Path
    expected_code: str
    upload: bool = True  # False: a FIFO, device, link or sparse file (no upload can carry it)
    kind: str = ""  # the class of fault (files, encoding, json, csv, time, units, images, ...)


# ---------------------------------------------------------------- small file helpers


def _copy(out: Path, name: str) -> Path:
    dst = out / name
    shutil.copytree(EXAMPLE, dst)
    return dst


def _rows(path: Path) -> list[list[str]]:
    return [line.split(",") for line in path.read_text().splitlines()]


def _write_rows(path: Path, rows: list[list[str]]) -> None:
    path.write_text("\n".join(",".join(r) for r in rows) + "\n")


def _set_cell(path: Path, row: int, column: str, value: str) -> None:
    """Data row ``row`` (0-based, header excluded) of ``column`` := ``value``."""
    rows = _rows(path)
    rows[row + 1][rows[0].index(column)] = value
    _write_rows(path, rows)


def _map_column(path: Path, columns: tuple[str, ...], fn: Callable[[float], float]) -> None:
    rows = _rows(path)
    idx = [rows[0].index(c) for c in columns]
    for r in rows[1:]:
        for i in idx:
            r[i] = f"{fn(float(r[i])):.9g}"
    _write_rows(path, rows)


def _header_only(path: Path) -> None:
    path.write_text(path.read_text().splitlines()[0] + "\n")


def _edit_json(path: Path, fn: Callable[[dict[str, Any]], None]) -> None:
    doc = json.loads(path.read_text())
    fn(doc)
    path.write_text(json.dumps(doc))


def _replace_json_text(path: Path, old: str, new: str) -> None:
    text = json.dumps(json.loads(path.read_text()))
    assert old in text, (old, text)
    path.write_text(text.replace(old, new, 1))


def zip_dir(src: Path, out: Path, top: str = "") -> Path:
    """``src`` zipped (Deflate) with paths relative to it, optionally under folder ``top``.

    A file name that is not UTF-8 keeps its raw bytes (stored as code page 437, as old
    zippers do), so the zip carries what the directory held."""
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        for p in sorted(src.rglob("*")):
            if p.is_file():
                name = top + p.relative_to(src).as_posix()
                try:
                    name.encode("utf-8")
                except UnicodeEncodeError:
                    name = os.fsencode(name).decode("cp437")
                z.write(p, name)
    return out


@dataclass(frozen=True, slots=True)
class RawEntry:
    """One member for :func:`raw_zip`: the bytes as stored, and what the headers claim."""

    name: bytes
    payload: bytes  # as stored (already compressed for method 8)
    size: int  # uncompressed size the headers claim
    crc: int
    method: int = 0
    flags: int = 0
    mode: int = 0o100644


def _stored(name: str, data: bytes) -> RawEntry:
    return RawEntry(name.encode(), data, len(data), zlib.crc32(data))


def _deflated(name: str, data: bytes) -> RawEntry:
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    return RawEntry(name.encode(), c.compress(data) + c.flush(), len(data), zlib.crc32(data), 8)


def zeros_deflated(n_mib: int) -> bytes:
    """A raw Deflate stream of ``n_mib`` MiB of zeros, made in a millisecond: one MiB
    compressed and sync-flushed (its back-references stay inside it), repeated, then an empty
    final block."""
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    part = c.compress(bytes(1 << 20)) + c.flush(zlib.Z_SYNC_FLUSH)
    return part * n_mib + b"\x03\x00"


def raw_zip(out: Path, entries: list[RawEntry]) -> Path:
    """A zip written byte by byte, so headers can lie (sizes, methods, flags, modes) and a
    hundred thousand members take a fraction of a second. Zip64 end records when needed."""
    local: list[bytes] = []
    central: list[bytes] = []
    offset = 0
    for e in entries:
        head = struct.pack("<IHHHHHIIIHH", 0x04034B50, 20, e.flags, e.method, 0, 0x21,
                           e.crc, len(e.payload), min(e.size, 0xFFFFFFFF), len(e.name), 0)
        local.append(head + e.name + e.payload)
        central.append(struct.pack(
            "<IHHHHHHIIIHHHHHII", 0x02014B50, 0x031E, 20, e.flags, e.method, 0, 0x21, e.crc,
            len(e.payload), min(e.size, 0xFFFFFFFF), len(e.name), 0, 0, 0, 0, e.mode << 16,
            offset) + e.name)
        offset += len(head) + len(e.name) + len(e.payload)
    cd = b"".join(central)
    n = len(entries)
    tail = b""
    if n > 0xFFFF:
        z64 = offset + len(cd)
        tail += struct.pack("<IQHHIIQQQQ", 0x06064B50, 44, 45, 45, 0, 0, n, n, len(cd), offset)
        tail += struct.pack("<IIQI", 0x07064B50, 0, z64, 1)
        tail += struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, 0xFFFF, 0xFFFF, len(cd), offset, 0)
    else:
        tail += struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, n, n, len(cd), offset, 0)
    out.write_bytes(b"".join(local) + cd + tail)
    return out


def _bundle_entries(src: Path) -> list[RawEntry]:
    return [_deflated(p.relative_to(src).as_posix(), p.read_bytes())
            for p in sorted(src.rglob("*")) if p.is_file()]


def _png(img: np.ndarray[Any, Any]) -> bytes:
    ok, buf = cv2.imencode(".png", img)
    assert ok
    return bytes(buf.tobytes())


def _jpeg(img: np.ndarray[Any, Any]) -> bytes:
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    return bytes(buf.tobytes())


def _scan_data_start(jpeg: bytes) -> int:
    """Offset of the first byte of entropy-coded data (after the first SOS segment)."""
    sos = jpeg.find(b"\xff\xda")
    return sos + 2 + int.from_bytes(jpeg[sos + 2:sos + 4], "big")


def _png_chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def png_bomb(width: int, height: int) -> bytes:
    """A real, complete 1-bit greyscale PNG of ``width`` x ``height`` zeros: tens of kilobytes
    that decode to width x height x 3 bytes."""
    row = b"\0" * (1 + (width + 7) // 8)
    z = zlib.compressobj(9)
    body = b"".join(z.compress(row) for _ in range(height)) + z.flush()
    ihdr = struct.pack(">IIBBBBB", width, height, 1, 0, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", ihdr) + _png_chunk(b"IDAT", body)
            + _png_chunk(b"IEND", b""))


def png_header_only(width: int, height: int) -> bytes:
    """A PNG whose header claims ``width`` x ``height`` followed by garbage."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", ihdr) + b"\x07" * 64


def _example_image(k: int = 2) -> np.ndarray[Any, Any]:
    img = cv2.imread(str(EXAMPLE / "frames" / f"{k:06d}.png"))
    assert img is not None
    return img


def _frames_as_jpeg(b: Path, jpeg: bytes, k: int = 2) -> None:
    """Frame ``k`` becomes ``frames/00000k.jpg`` holding ``jpeg``."""
    (b / "frames" / f"{k:06d}.png").unlink()
    (b / "frames" / f"{k:06d}.jpg").write_bytes(jpeg)
    p = b / "frames.csv"
    p.write_text(p.read_text().replace(f"frames/{k:06d}.png", f"frames/{k:06d}.jpg"))


def _as_video(b: Path) -> None:
    from hdmap.bundle.writer import write_video

    imgs = [np.asarray(cv2.imread(str(p)), dtype=np.uint8)
            for p in sorted((b / "frames").glob("*.png"))]
    t = np.array([int(r[0]) for r in _rows(b / "frames.csv")[1:]], dtype=np.int64)
    shutil.rmtree(b / "frames")
    write_video(b, t, imgs, fps=5.0)


def write_sensorlogger(root: Path, platform: str = "android") -> Path:
    """A Sensor Logger export as the app documents it (UNITS.md, COORDINATES.md)."""
    root.mkdir(parents=True)
    t0 = 1_700_000_000_000_000_000
    (root / "Metadata.csv").write_text(
        "version,device name,recording epoch time,recording time,platform,appVersion\n"
        f"3,Pixel 7,{t0 // 1_000_000},2023-11-14_22-13-20,{platform},1.30.0\n")
    loc = ["time,seconds_elapsed,bearingAccuracy,speedAccuracy,verticalAccuracy,"
           "horizontalAccuracy,speed,bearing,altitude,longitude,latitude"]
    for k in range(11):
        loc.append(f"{t0 + k * 100_000_000},{k / 10},-1,0.5,3.0,4.5,8.0,90.0,1050.0,"
                   f"{-114.0719 + k * 1e-5:.7f},51.0466")
    (root / "Location.csv").write_text("\n".join(loc) + "\n")
    ori = ["time,seconds_elapsed,qz,qy,qx,qw,roll,pitch,yaw"]
    for k in range(21):
        ori.append(f"{t0 + k * 50_000_000},{k / 20},0.0,0.0,0.0,1.0,0.01,0.02,0.5")
    (root / "Orientation.csv").write_text("\n".join(ori) + "\n")
    acc = ["time,seconds_elapsed,z,y,x"] + [
        f"{t0 + k * 10_000_000},{k / 100},9.81,0.0,0.1" for k in range(101)]
    (root / "TotalAcceleration.csv").write_text("\n".join(acc) + "\n")
    gyr = ["time,seconds_elapsed,z,y,x"] + [
        f"{t0 + k * 10_000_000},{k / 100},0.35,0.01,0.0" for k in range(101)]
    (root / "Gyroscope.csv").write_text("\n".join(gyr) + "\n")
    return root


def sensorlogger_bundle(root: Path) -> Path:
    """A bundle whose manifest names a Sensor Logger export (``export/``), with the example's
    intrinsics and five frames inside the export's span: what an upload of one carries."""
    root.mkdir()
    export = write_sensorlogger(root / "export")
    t0 = int(_rows(export / "Location.csv")[1][0])
    return _with_frames(root, {"format": "sensorlogger", "path": "export"},
                        t0 + 100_000_000, 100_000_000)


def _with_frames(root: Path, sensors: dict[str, str], t0: int, step: int) -> Path:
    """``root`` given the example's manifest (with ``sensors``), its intrinsics and its first
    five frames, at ``t0``, ``t0 + step``, ..."""
    shutil.copy(EXAMPLE / "intrinsics.json", root / "intrinsics.json")
    manifest = json.loads((EXAMPLE / "manifest.json").read_text())
    manifest["sensors"] = sensors
    (root / "manifest.json").write_text(json.dumps(manifest))
    (root / "frames").mkdir()
    rows = ["t_ns,file"]
    for k in range(5):
        name = f"frames/{k:06d}.png"
        shutil.copy(EXAMPLE / name, root / name)
        rows.append(f"{t0 + k * step},{name}")
    (root / "frames.csv").write_text("\n".join(rows) + "\n")
    return root


def _log_lines() -> list[str]:
    return PIXEL6.read_text().splitlines()


def _write_log(path: Path, lines: list[str]) -> Path:
    path.write_text("\n".join(lines) + "\n")
    return path


def _edit_log(lines: list[str], kind: str, column: str,
              fn: Callable[[str], str], only: int | None = None) -> list[str]:
    """Apply ``fn`` to ``column`` of ``kind`` rows (all, or only the ``only``-th one)."""
    header = next(line for line in lines if line.startswith(f"# {kind},"))
    col = header[2:].split(",").index(column)
    out, seen = [], 0
    for line in lines:
        if line.startswith(kind + ","):
            cells = line.split(",")
            if only is None or seen == only:
                cells[col] = fn(cells[col])
            seen += 1
            line = ",".join(cells)
        out.append(line)
    return out


def _gnsslogger_bundle(root: Path, log_lines: list[str] | None = None) -> Path:
    """A bundle holding the real pixel6 log, the example's intrinsics and five frames timed
    inside the log's span (FLP preferred is not needed: frames sit between GPS fixes)."""
    root.mkdir()
    _write_log(root / "gnss_log.txt", log_lines if log_lines is not None else _log_lines())
    return _with_frames(root, {"format": "gnsslogger", "path": "gnss_log.txt"},
                        1699400640000000000, 33_333_333)


# ---------------------------------------------------------------- the corpus


class _Corpus:
    def __init__(self, out: Path, big: bool) -> None:
        self.out = out
        self.big = big
        self.cases: list[Case] = []

    def add(self, name: str, path: Path, code: str, kind: str, upload: bool = True) -> None:
        self.cases.append(Case(name, path, code, upload, kind))

    def bundle(self, name: str, code: str, kind: str, mutate: Callable[[Path], object],
               upload: bool = True) -> None:
        b = _copy(self.out, name)
        mutate(b)
        self.add(name, b, code, kind, upload)

    def zipped(self, name: str, code: str, kind: str, entries: list[RawEntry]) -> None:
        self.add(name, raw_zip(self.out / f"{name}.zip", entries), code, kind)


def make_corpus(out_dir: Path, big: bool | None = None) -> list[Case]:
    """Write every malformed case under ``out_dir`` (created) and return them."""
    if not EXAMPLE.is_dir() or not PIXEL6.is_file():
        raise FileNotFoundError(f"corpus sources missing: {EXAMPLE} and {PIXEL6}")
    if big is None:
        big = os.environ.get("HDMAP_BIG_CORPUS", "") not in ("", "0")
    out_dir.mkdir(parents=True, exist_ok=True)
    c = _Corpus(out_dir, big)
    for part in (_files, _encoding, _json, _csv, _times, _units, _images, _video, _zips,
                 _gnsslogger, _sensorlogger):
        part(c)
    names = [x.name for x in c.cases]
    assert len(names) == len(set(names)), "case names must be unique"
    return c.cases


def _files(c: _Corpus) -> None:
    out = c.out
    c.add("path_not_found", out / "does-not-exist", "bundle.not_found", "files")
    (out / "notes.txt").write_text("hello, not a recording\n")
    c.add("not_a_bundle", out / "notes.txt", "bundle.not_a_bundle", "files")
    (out / "empty.txt").write_bytes(b"")
    c.add("zero_byte_file", out / "empty.txt", "bundle.empty_file", "files")
    fifo = out / "fifo.zip"
    os.mkfifo(fifo)
    c.add("fifo_path", fifo, "bundle.not_regular_file", "files", upload=False)
    c.add("device_path", Path("/dev/zero"), "bundle.not_regular_file", "files", upload=False)

    def fifo_inside(b: Path) -> None:
        (b / "gnss.csv").unlink()
        os.mkfifo(b / "gnss.csv")
    c.bundle("fifo_inside_bundle", "bundle.not_regular_file", "files", fifo_inside, upload=False)

    outside = out / "outside-secret.png"
    shutil.copy(EXAMPLE / "frames" / "000003.png", outside)

    def link_out(b: Path) -> None:
        (b / "frames" / "000003.png").unlink()
        os.symlink(outside, b / "frames" / "000003.png")
    c.bundle("symlink_out_of_bundle", "bundle.unsafe_link", "files", link_out, upload=False)

    def link_dangling(b: Path) -> None:
        (b / "obd.csv").unlink()
        os.symlink(b / "no-such-file", b / "obd.csv")
    c.bundle("symlink_dangling", "bundle.unsafe_link", "files", link_dangling, upload=False)

    def link_loop(b: Path) -> None:
        os.symlink(b / "loop-b.csv", b / "loop-a.csv")
        os.symlink(b / "loop-a.csv", b / "loop-b.csv")
    c.bundle("symlink_loop", "bundle.unsafe_link", "files", link_loop, upload=False)

    def many_unknown(b: Path) -> None:
        (b / "junk").mkdir()
        for i in range(2000):
            (b / "junk" / f"{i}.txt").write_bytes(b"")
    c.bundle("two_thousand_unknown_files", "bundle.unknown_file", "files", many_unknown)
    c.bundle("non_utf8_file_name", "bundle.unknown_file", "escapes",
             lambda b: (b / os.fsdecode(b"caf\xe9-\xff.txt")).write_text("x"))

    def sparse(b: Path) -> None:
        with (b / "frames" / "huge.bin").open("wb") as f:
            f.truncate(9 * 1024**3)
    c.bundle("directory_over_size_limit", "bundle.too_large", "files", sparse, upload=False)
    for name in ("manifest.json", "intrinsics.json", "gnss.csv", "orientation.csv",
                 "frames/000003.png"):
        c.bundle(f"missing_{name.replace('/', '_').replace('.', '_')}", "bundle.missing_file",
                 "files", lambda b, n=name: (b / n).unlink())
    for name in ("manifest.json", "intrinsics.json", "gnss.csv", "frames.csv", "accel.csv"):
        c.bundle(f"zero_byte_{name.replace('.', '_')}", "bundle.empty_file", "files",
                 lambda b, n=name: (b / n).write_bytes(b""))
    c.bundle("unknown_file", "bundle.unknown_file", "files",
             lambda b: (b / "notes.txt").write_text("x"))
    c.bundle("escape_codes_in_file_name", "bundle.unknown_file", "escapes",
             lambda b: (b / f"{ESC}evil.txt").write_text("x"))


def _encoding(c: _Corpus) -> None:
    def utf16(b: Path, name: str = "gnss.csv", bom: bool = True) -> None:
        text = (b / name).read_text()
        (b / name).write_bytes((codecs.BOM_UTF16_LE if bom else b"") + text.encode("utf-16-le"))
    c.bundle("utf16_bom_gnss_csv", "bundle.bad_encoding", "encoding", utf16)
    c.bundle("utf16_no_bom_orientation_csv", "bundle.bad_encoding", "encoding",
             lambda b: utf16(b, "orientation.csv", bom=False))
    c.bundle("utf16_manifest", "bundle.bad_encoding", "encoding",
             lambda b: utf16(b, "manifest.json"))
    c.bundle("utf32_intrinsics", "bundle.bad_encoding", "encoding",
             lambda b: (b / "intrinsics.json").write_bytes(
                 (b / "intrinsics.json").read_text().encode("utf-32")))
    rng = np.random.default_rng(17)
    c.bundle("binary_garbage_gnss_csv", "bundle.bad_encoding", "encoding",
             lambda b: (b / "gnss.csv").write_bytes(rng.integers(0, 256, 4096, np.uint8)
                                                    .tobytes()))
    c.bundle("binary_garbage_frames_csv", "bundle.bad_encoding", "encoding",
             lambda b: (b / "frames.csv").write_bytes(b"t_ns,file\n\x00\x01\x02\xff\xfe"))
    c.bundle("latin1_byte_in_csv", "bundle.bad_encoding", "encoding",
             lambda b: (b / "gnss.csv").write_bytes(
                 (b / "gnss.csv").read_bytes().replace(b",GPS", b",GPS\xe9", 1)))
    digits = rng.integers(48, 58, 1024 * 1024, np.uint8)
    digits[4::5] = ord(",")
    chunk = digits.tobytes()  # random numbers: a zip of it is not a bomb (about 2x)

    def one_line(size: int) -> Callable[[Path], object]:
        def f(b: Path) -> None:
            with (b / "accel.csv").open("wb") as out:
                out.write(b"t_ns,x,y,z,")
                for _ in range(size // len(chunk)):
                    out.write(chunk)
        return f
    c.bundle("one_line_csv_8mb", "bundle.line_too_long", "encoding", one_line(8 * 1024**2))
    if c.big:  # 100 MB is read and refused by its line length, 200 MB by its size
        c.bundle("one_line_csv_100mb", "bundle.line_too_long", "encoding",
                 one_line(100 * 1024**2))
        c.bundle("one_line_csv_200mb", "bundle.file_too_large", "encoding",
                 one_line(200 * 1024**2))
    def long_cell(b: Path) -> None:  # 200,000 rows and one 60 KB cell: no fixed-width blow-up
        t0 = 1780000000000000000
        rows = [f"{t0 + k * 5_000_000},9.80665,0,0" for k in range(200_000)]
        rows[1000] = f"{t0 + 1000 * 5_000_000},{'x' * 60_000},0,0"
        (b / "accel.csv").write_text("t_ns,x,y,z\n" + "\n".join(rows) + "\n")
    c.bundle("one_60kb_cell_in_200000_rows", "csv.bad_value", "encoding", long_cell)

    def too_big(b: Path) -> None:
        with (b / "mag.csv").open("r+b") as f:
            f.truncate(129 * 1024**2)
    c.bundle("csv_over_128_mib", "bundle.file_too_large", "files", too_big, upload=False)
    c.bundle("huge_header_line", "bundle.line_too_long", "encoding",
             lambda b: (b / "gnss.csv").write_text("t_ns," + "lat_deg" * 20_000 + "\n1,2\n"))
    c.bundle("header_echo_capped", "csv.bad_header", "escapes",
             lambda b: (b / "gnss.csv").write_text(
                 "t_ns," + ",".join(f"{ESC}col{i}" for i in range(2000)) + "\n1\n"))


def _json(c: _Corpus) -> None:
    def text(name: str, body: str) -> Callable[[Path], object]:
        return lambda b: (b / name).write_text(body)

    c.bundle("manifest_invalid_json", "manifest.invalid_json", "json", text("manifest.json", "{"))
    c.bundle("intrinsics_invalid_json", "intrinsics.invalid_json", "json",
             text("intrinsics.json", "[1,"))
    deep = "[" * 10_000 + "]" * 10_000
    c.bundle("manifest_nested_10000_deep", "manifest.invalid_json", "json",
             lambda b: _replace_json_text(b / "manifest.json", '"Pixel 7"', deep))
    c.bundle("intrinsics_nested_10000_deep", "intrinsics.invalid_json", "json",
             text("intrinsics.json", '{"a":' * 10_000 + "1" + "}" * 10_000))
    c.bundle("manifest_duplicate_key", "manifest.duplicate_key", "json",
             lambda b: _replace_json_text(b / "manifest.json", '"format_version": 1',
                                          '"format_version": 1, "format_version": 2'))
    c.bundle("intrinsics_duplicate_key", "intrinsics.duplicate_key", "json",
             lambda b: _replace_json_text(b / "intrinsics.json", '"fx": 140.0',
                                          '"fx": 140.0, "fx": 1.0'))
    for name, literal, code in (("nan", "NaN", "intrinsics.invalid_json"),
                                ("infinity", "Infinity", "intrinsics.invalid_json"),
                                ("1e400", "1e400", "intrinsics.invalid_json"),
                                ("1e308", "1e308", "intrinsics.schema"),
                                ("zero", "0", "intrinsics.schema"),
                                ("string", '"140"', "intrinsics.schema")):
        c.bundle(f"intrinsics_fx_{name}", code, "json",
                 lambda b, v=literal: _replace_json_text(b / "intrinsics.json", '"fx": 140.0',
                                                         f'"fx": {v}'))
    c.bundle("intrinsics_width_beyond_int64", "intrinsics.schema", "json",
             lambda b: _replace_json_text(b / "intrinsics.json", '"width": 160',
                                          f'"width": {10**30}'))
    c.bundle("intrinsics_width_5000_digits", "intrinsics.invalid_json", "json",
             lambda b: _replace_json_text(b / "intrinsics.json", '"width": 160',
                                          '"width": ' + "9" * 5000))
    c.bundle("intrinsics_principal_point_outside", "intrinsics.inconsistent", "json",
             lambda b: _edit_json(b / "intrinsics.json", lambda d: d.update(cx=1000.0)))
    c.bundle("manifest_top_level_array", "manifest.schema", "json",
             text("manifest.json", "[1, 2, 3]"))
    c.bundle("manifest_sensors_wrong_type", "manifest.schema", "json",
             lambda b: _edit_json(b / "manifest.json", lambda d: d.update(sensors=[1])))
    c.bundle("manifest_unknown_format", "manifest.unknown_format", "json",
             lambda b: _edit_json(b / "manifest.json", lambda d: d.update(format="other")))
    c.bundle("manifest_unknown_version", "manifest.unknown_version", "json",
             lambda b: _edit_json(b / "manifest.json", lambda d: d.update(format_version=9)))
    c.bundle("manifest_bad_uuid", "manifest.schema", "json",
             lambda b: _edit_json(b / "manifest.json", lambda d: d.update(session_id="x")))
    for name, when in (("impossible_date", "2026-02-30T25:61:00Z"),
                       ("year_1970", "1970-01-01T00:00:00Z"),
                       ("year_2200", "2200-05-28T20:26:40Z")):
        c.bundle(f"manifest_start_{name}", "manifest.bad_time", "time",
                 lambda b, w=when: _edit_json(b / "manifest.json",
                                              lambda d: d.update(start_time_utc=w)))
    c.bundle("manifest_clock_offset_beyond_int64", "manifest.schema", "json",
             lambda b: _edit_json(b / "manifest.json",
                                  lambda d: d["camera"].update(clock_offset_ns=10**20)))

    def bad_mount(d: dict[str, Any]) -> None:
        d["camera"].update(mount="matrix", body_from_camera=[[1, 0, 0], [0, 1, 0], [0, 0, 0.5]])
    c.bundle("manifest_mount_not_a_rotation", "manifest.bad_mount", "json",
             lambda b: _edit_json(b / "manifest.json", bad_mount))


def _csv(c: _Corpus) -> None:
    def cell(file: str, row: int, column: str, value: str) -> Callable[[Path], object]:
        return lambda b: _set_cell(b / file, row, column, value)

    def short_row(b: Path) -> None:  # a line cut after its longitude: a required value lacks
        rows = _rows(b / "gnss.csv")
        rows[6] = rows[6][:3]
        _write_rows(b / "gnss.csv", rows)
    c.bundle("gnss_short_row", "csv.short_row", "csv", short_row)
    c.bundle("gnss_bad_header", "csv.bad_header", "csv",
             lambda b: (b / "gnss.csv").write_text(
                 (b / "gnss.csv").read_text().replace("lat_deg", "latitude", 1)))
    for name, file, row, column, value, code in (
            ("gnss_lat_not_a_number", "gnss.csv", 5, "lat_deg", "abc", "csv.bad_value"),
            ("gnss_lat_nan", "gnss.csv", 5, "lat_deg", "nan", "csv.non_finite"),
            ("gnss_height_inf", "gnss.csv", 5, "height_m", "inf", "csv.non_finite"),
            ("gnss_lat_1e308", "gnss.csv", 5, "lat_deg", "1e308", "gnss.lat_out_of_range"),
            ("gnss_lat_91", "gnss.csv", 5, "lat_deg", "91.0", "gnss.lat_out_of_range"),
            ("gnss_lon_181", "gnss.csv", 5, "lon_deg", "-181.0", "gnss.lon_out_of_range"),
            ("gnss_negative_accuracy", "gnss.csv", 5, "h_acc_m", "-3", "gnss.bad_accuracy"),
            ("gnss_height_1e6", "gnss.csv", 5, "height_m", "1e6", "gnss.height_out_of_range"),
            ("gnss_damaged_optional_speed", "gnss.csv", 5, "speed_mps", "1O.5",
             "csv.bad_value"),
            ("t_ns_arabic_indic_digits", "gnss.csv", 5, "t_ns", "١٧٨٠٠٠٠٠٠٠٢٥٠٠٠٠٠٠٠",
             "csv.bad_value"),
            ("t_ns_superscript_digits", "gnss.csv", 5, "t_ns", "¹⁷⁸⁰", "csv.bad_value"),
            ("t_ns_beyond_int64", "gnss.csv", 5, "t_ns", "9999999999999999999",
             "csv.bad_value"),
            ("t_ns_30_digits", "orientation.csv", 5, "t_ns", "1" * 30, "csv.bad_value"),
            ("t_ns_negative", "gnss.csv", 5, "t_ns", "-1780000000250000000", "csv.bad_value"),
            ("t_ns_float", "gnss.csv", 5, "t_ns", "1.78e18", "csv.bad_value"),
            ("escape_codes_in_value", "gnss.csv", 5, "lat_deg", f"{ESC}51.0", "csv.bad_value"),
            ("orientation_nan", "orientation.csv", 3, "qw", "NaN", "csv.non_finite"),
            ("orientation_bad_quaternion", "orientation.csv", 4, "qw", "2.0",
             "orientation.bad_quaternion"),
            ("gnss_duplicate_time", "gnss.csv", 6, "t_ns", "1780000000250000000",
             "gnss.duplicate_time"),
            ("gnss_non_monotonic_time", "gnss.csv", 6, "t_ns", "1780000000100000000",
             "gnss.non_monotonic_time"),
            ("orientation_non_monotonic_time", "orientation.csv", 9, "t_ns",
             "1780000000000000001", "orientation.non_monotonic_time"),
            ("frames_duplicate_time", "frames.csv", 2, "t_ns", "1780000000300000000",
             "frames.duplicate_time")):
        c.bundle(name, code, "csv", cell(file, row, column, value))
    for name in ("gnss", "orientation", "frames", "accel"):
        c.bundle(f"header_only_{name}", f"{name}.empty", "csv",
                 lambda b, n=name: _header_only(b / f"{n}.csv"))
    c.bundle("too_many_fields_in_row", "csv.bad_header", "csv",
             lambda b: (b / "obd.csv").write_text("t_ns,speed_mps\n1780000000000000000,1\n"
                                                  "1780000000500000000,1,2,3\n"))


def _times(c: _Corpus) -> None:
    shift_1970 = -1_779_000_000_000_000_000  # 2026 -> 1970
    shift_2200 = 5_500_000_000_000_000_000  # 2026 -> 2200

    def shifted(file: str, by: int) -> Callable[[Path], object]:
        def f(b: Path) -> None:
            rows = _rows(b / file)
            for r in rows[1:]:
                r[0] = str(int(r[0]) + by)
            _write_rows(b / file, rows)
        return f
    c.bundle("gnss_times_in_1970", "gnss.time_out_of_range", "time",
             shifted("gnss.csv", shift_1970))
    c.bundle("orientation_times_in_2200", "orientation.time_out_of_range", "time",
             shifted("orientation.csv", shift_2200))
    c.bundle("frames_in_1970_by_clock_offset", "frames.time_out_of_range", "time",
             lambda b: _edit_json(b / "manifest.json",
                                  lambda d: d["camera"].update(clock_offset_ns=shift_1970)))

    def gap(b: Path) -> None:
        rows = _rows(b / "gnss.csv")
        _write_rows(b / "gnss.csv", rows[:11] + rows[59:])
    c.bundle("gnss_gap_with_frames_inside", "gnss.gap", "time", gap)
    c.bundle("frames_outside_gnss_span", "frames.outside_gnss_span", "time",
             shifted("frames.csv", 60_000_000_000))


def _units(c: _Corpus) -> None:
    c.bundle("accel_in_g", "accel.wrong_unit", "units",
             lambda b: _map_column(b / "accel.csv", ("x", "y", "z"), lambda v: v / 9.80665))
    c.bundle("gyro_in_deg_per_s", "gyro.wrong_unit", "units",
             lambda b: _map_column(b / "gyro.csv", ("z",), lambda v: 0.35 * 57.2958))
    c.bundle("mag_in_gauss", "mag.wrong_unit", "units",
             lambda b: _map_column(b / "mag.csv", ("x", "y", "z"), lambda v: v / 100.0))

    def degrees_convention(b: Path) -> None:
        _edit_json(b / "manifest.json", lambda d: d["sensors"].update(
            orientation={"convention": "android_orientation_deg",
                         "heading_reference": "magnetic"}))
        t = [r[0] for r in _rows(b / "orientation.csv")[1:]]
        rows = [["t_ns", "azimuth_deg", "pitch_deg", "roll_deg"]] + [
            [x, "5156.6", "0.5", "1.0"] for x in t]  # 90 rad written as if degrees: 5156.6
        _write_rows(b / "orientation.csv", rows)
    c.bundle("orientation_deg_out_of_range", "orientation.out_of_range", "units",
             degrees_convention)


def _images(c: _Corpus) -> None:
    img = _example_image()
    c.bundle("image_garbage_png", "frames.unreadable_image", "images",
             lambda b: (b / "frames" / "000002.png").write_bytes(b"\x89PNG broken"))
    c.bundle("image_not_png_or_jpeg", "frames.unreadable_image", "images",
             lambda b: (b / "frames" / "000002.png").write_bytes(b"BM" + b"\0" * 100))
    jpg = _jpeg(img)
    c.bundle("jpeg_truncated", "frames.unreadable_image", "images",
             lambda b: _frames_as_jpeg(b, jpg[: len(jpg) * 6 // 10]))
    c.bundle("jpeg_corrupted_header", "frames.unreadable_image", "images",
             lambda b: _frames_as_jpeg(b, jpg[:4] + b"\x13" * 200 + jpg[204:]))
    photo = (REAL / "phone-photos" / "berlin-01.jpg").read_bytes()
    c.bundle("real_photo_truncated", "frames.unreadable_image", "images",
             lambda b: _frames_as_jpeg(b, photo[: len(photo) // 3]))
    scan = _scan_data_start(jpg)
    mid = (scan + len(jpg)) // 2  # 200 zero bytes inside the scan: a bad Huffman code
    c.bundle("jpeg_damaged_scan_data", "frames.unreadable_image", "images",
             lambda b: _frames_as_jpeg(b, jpg[:mid] + bytes(200) + jpg[mid + 200:]))
    half = len(photo) // 2  # 4 KB of zeros in the middle of a real photo's scan data
    c.bundle("real_photo_damaged_scan_data", "frames.unreadable_image", "images",
             lambda b: _frames_as_jpeg(b, photo[:half] + bytes(4096) + photo[half + 4096:]))
    png = _png(img)
    c.bundle("png_truncated", "frames.unreadable_image", "images",
             lambda b: (b / "frames" / "000002.png").write_bytes(png[: len(png) // 2]))
    c.bundle("png_header_claims_60000x60000", "frames.image_too_large", "images",
             lambda b: (b / "frames" / "000002.png").write_bytes(png_header_only(60000, 60000)))
    bomb = png_bomb(24000, 24000)
    c.bundle("png_decodes_to_24000x24000", "frames.image_too_large", "images",
             lambda b: (b / "frames" / "000002.png").write_bytes(bomb))

    def jpeg_huge(b: Path) -> None:  # SOF0 patched to claim 60000 x 60000
        at = jpg.find(b"\xff\xc0")
        patched = jpg[:at + 5] + struct.pack(">HH", 60000, 60000) + jpg[at + 9:]
        _frames_as_jpeg(b, patched)
    c.bundle("jpeg_header_claims_60000x60000", "frames.image_too_large", "images", jpeg_huge)
    c.bundle("image_wrong_size", "frames.wrong_size", "images",
             lambda b: (b / "frames" / "000004.png").write_bytes(
                 _png(np.zeros((100, 100, 3), np.uint8))))
    c.bundle("zero_byte_image", "bundle.empty_file", "images",
             lambda b: (b / "frames" / "000002.png").write_bytes(b""))


def _video(c: _Corpus) -> None:
    def video(then: Callable[[Path], object] | None = None) -> Callable[[Path], object]:
        def f(b: Path) -> None:
            _as_video(b)
            if then is not None:
                then(b)
        return f

    def index(row: int, value: str) -> Callable[[Path], object]:
        return lambda b: _set_cell(b / "frames.csv", row, "frame_index", value)

    c.bundle("video_negative_frame_index", "frames.bad_frame_index", "video",
             video(index(3, "-1")))
    c.bundle("video_fractional_frame_index", "frames.bad_frame_index", "video",
             video(index(3, "2.5")))
    c.bundle("video_frame_index_1e30", "frames.bad_frame_index", "video",
             video(index(3, "1e30")))
    c.bundle("video_frame_index_beyond_video", "frames.video_frame_missing", "video",
             video(index(14, "500")))
    c.bundle("video_junk", "frames.video_unreadable", "video",
             video(lambda b: (b / "video.mp4").write_bytes(b"not a video")))
    c.bundle("video_empty", "bundle.empty_file", "video",
             video(lambda b: (b / "video.mp4").write_bytes(b"")))

    def truncate(b: Path) -> None:
        data = (b / "video.mp4").read_bytes()
        (b / "video.mp4").write_bytes(data[: len(data) // 2])
    c.bundle("video_truncated", "frames.video_unreadable", "video", video(truncate))
    c.bundle("video_missing", "bundle.missing_file", "video",
             video(lambda b: (b / "video.mp4").unlink()))


def _zips(c: _Corpus) -> None:
    out = c.out
    src = _copy(out, "zip_source")
    good = zip_dir(src, out / "zip_source.zip")
    data = good.read_bytes()
    (out / "zip_truncated.zip").write_bytes(data[: len(data) // 2])
    c.add("zip_truncated", out / "zip_truncated.zip", "zip.bad_zip", "zip")
    (out / "zip_fake.zip").write_bytes(b"PK\x03\x04 this is not really a zip")
    c.add("zip_not_really", out / "zip_fake.zip", "zip.bad_zip", "zip")
    (out / "zip_zero_bytes.zip").write_bytes(b"")
    c.add("zip_zero_bytes", out / "zip_zero_bytes.zip", "zip.bad_zip", "zip")
    entries = _bundle_entries(src)

    def with_entry(name: bytes, fn: Callable[[RawEntry], RawEntry]) -> list[RawEntry]:
        return [fn(e) if e.name == name else e for e in entries]
    c.zipped("zip_slip", "zip.unsafe_path", "zip", [*entries, _stored("../../evil.txt", b"x")])
    c.zipped("zip_absolute_path", "zip.unsafe_path", "zip",
             [*entries, _stored("/etc/cron.d/evil", b"x")])
    c.zipped("zip_drive_letter", "zip.unsafe_path", "zip",
             [*entries, _stored("C:\\Windows\\evil.txt", b"x")])
    link = _stored("frames/link.png", b"/etc/passwd")
    c.zipped("zip_symlink", "zip.link", "zip",
             [*entries, RawEntry(link.name, link.payload, link.size, link.crc,
                                 mode=stat.S_IFLNK | 0o777)])
    c.zipped("zip_bomb", "zip.bomb_ratio", "zip",
             [*entries, _deflated("frames/zeros.png", b"\0" * 20_000_000)])
    manifest = next(e for e in entries if e.name == b"manifest.json")
    c.zipped("zip_manifest_inflates_to_1gib", "zip.bad_member", "zip",  # declares 600 bytes
             with_entry(b"manifest.json", lambda e: RawEntry(e.name, zeros_deflated(1024), 600,
                                                             manifest.crc, 8)))
    bz_bomb = bz2.compress(bytes(64 << 20))  # 64 MiB in 79 bytes
    c.zipped("zip_csv_bzip2_inflates_past_its_size", "zip.bad_member", "zip",
             with_entry(b"gnss.csv", lambda e: RawEntry(e.name, bz_bomb, e.size, e.crc, 12)))
    one_mb = _deflated("", bytes(1_000_000))  # each under the old 1,000,000-byte floor
    c.zipped("zip_1024_entries_of_1mb_zeros", "zip.bomb_ratio", "zip",
             [*entries, *[RawEntry(f"frames/zeros{i:04d}.bin".encode(), one_mb.payload,
                                   one_mb.size, one_mb.crc, 8) for i in range(1024)]])
    lying = [RawEntry(f"frames/big{i}.png".encode(), b"x", 3_500_000_000, 0) for i in range(5)]
    c.zipped("zip_declares_17_5_gb", "zip.too_large", "zip", [*entries, *lying])
    many = [RawEntry(f"f/{i}".encode(), b"", 0, 0) for i in range(100_000)]
    c.zipped("zip_100000_members", "zip.too_many_entries", "zip", many)
    c.zipped("zip_duplicate_entry", "zip.duplicate_entry", "zip",
             [*entries, next(e for e in entries if e.name == b"gnss.csv")])

    c.zipped("zip_encrypted_member", "zip.encrypted", "zip",
             with_entry(b"gnss.csv", lambda e: RawEntry(e.name, e.payload, e.size, e.crc,
                                                        e.method, flags=0x1)))
    c.zipped("zip_deflate64_member", "zip.unsupported_compression", "zip",
             with_entry(b"gnss.csv", lambda e: RawEntry(e.name, e.payload, e.size, e.crc,
                                                        method=9)))
    c.zipped("zip_damaged_member_data", "zip.bad_member", "zip",
             with_entry(b"gnss.csv", lambda e: RawEntry(
                 e.name, e.payload[:40] + bytes(b ^ 0x5A for b in e.payload[40:80])
                 + e.payload[80:], e.size, e.crc, e.method)))
    c.zipped("zip_member_bad_crc", "zip.bad_member", "zip",
             with_entry(b"manifest.json", lambda e: RawEntry(e.name, e.payload, e.size,
                                                             e.crc ^ 0xFFFF, e.method)))
    c.zipped("zip_escape_codes_in_name", "bundle.unknown_file", "escapes",
             [*entries, _stored(f"{ESC}.txt", b"x")])


def _gnsslogger(c: _Corpus) -> None:
    out = c.out
    lines = _log_lines()

    def log(name: str, code: str, body: list[str] | bytes, kind: str = "gnsslogger") -> None:
        p = out / f"{name}.txt"
        if isinstance(body, bytes):
            p.write_bytes(body)
        else:
            _write_log(p, body)
        c.add(name, p, code, kind)

    text = "\n".join(lines) + "\n"
    log("gnsslogger_utf16", "bundle.bad_encoding", codecs.BOM_UTF16_LE + text.encode("utf-16-le"))
    log("gnsslogger_utf16_no_bom", "bundle.bad_encoding", text.encode("utf-16-le"))
    log("gnsslogger_latin1_byte", "bundle.bad_encoding",
        text.replace("Fix,GPS", "Fix,GPS\xe9", 1).encode("latin-1"))
    long_line = "# Header Description:\n# Fix," + "x" * 100_000 + "\n"
    log("gnsslogger_long_line", "bundle.line_too_long", long_line.encode())
    log("gnsslogger_fix_times_in_1970", "gnsslogger.time_out_of_range",
        _edit_log(lines, "Fix", "UnixTimeMillis", lambda v: str(int(float(v)) - 1699000000000)))
    log("gnsslogger_fix_times_in_2200", "gnsslogger.time_out_of_range",
        _edit_log(lines, "Fix", "UnixTimeMillis", lambda v: str(int(float(v)) * 4)))
    log("gnsslogger_lat_91", "gnss.lat_out_of_range",
        _edit_log(lines, "Fix", "LatitudeDegrees", lambda v: "91.0", only=3))
    log("gnsslogger_orientation_720_deg", "orientation.out_of_range",
        _edit_log(lines, "OrientationDeg", "yawDeg", lambda v: "720"))
    in_g = lines
    for axis in "XYZ":
        in_g = _edit_log(in_g, "UncalAccel", f"UncalAccel{axis}Mps2",
                         lambda v: f"{float(v) / 9.80665:.6f}")
    log("gnsslogger_accel_in_g", "accel.wrong_unit", in_g, "units")
    no_fix = [line for line in lines if not line.startswith("Fix,")]
    log("gnsslogger_no_fix_rows", "bundle.missing_file", no_fix)
    header = [line.replace("LatitudeDegrees", "Lat") if line.startswith("# Fix,") else line
              for line in lines]
    log("gnsslogger_fix_header_lacks_latitude", "csv.bad_header", header)
    gps = [i for i, line in enumerate(lines) if line.startswith("Fix,GPS")]
    swapped = list(lines)
    swapped[gps[3]], swapped[gps[4]] = swapped[gps[4]], swapped[gps[3]]
    log("gnsslogger_non_monotonic_fixes", "gnss.non_monotonic_time", swapped)
    dup = list(lines)
    dup.insert(gps[5], lines[gps[5]])
    log("gnsslogger_duplicate_fix", "gnss.duplicate_time", dup)
    b = _gnsslogger_bundle(out / "gnsslogger_bundle_missing_log")
    (b / "gnss_log.txt").unlink()
    c.add("gnsslogger_bundle_missing_log", b, "bundle.missing_file", "gnsslogger")
    b = _gnsslogger_bundle(out / "gnsslogger_bundle_utf16_log")
    (b / "gnss_log.txt").write_bytes(codecs.BOM_UTF16_LE + text.encode("utf-16-le"))
    c.add("gnsslogger_bundle_utf16_log", b, "bundle.bad_encoding", "encoding")


def _sensorlogger(c: _Corpus) -> None:
    out = c.out

    def sl(name: str, code: str, mutate: Callable[[Path], object], kind: str = "sensorlogger",
           platform: str = "android") -> None:
        root = write_sensorlogger(out / name, platform)
        mutate(root)
        c.add(name, root, code, kind)

    sl("sensorlogger_no_location", "bundle.missing_file",
       lambda r: (r / "Location.csv").unlink())
    sl("sensorlogger_no_orientation", "bundle.missing_file",
       lambda r: (r / "Orientation.csv").unlink())
    b = sensorlogger_bundle(out / "sensorlogger_bundle_no_orientation")
    (b / "export" / "Orientation.csv").unlink()
    c.add("sensorlogger_bundle_no_orientation", b, "bundle.missing_file", "sensorlogger")
    sl("sensorlogger_header_only_location", "gnss.empty",
       lambda r: _header_only(r / "Location.csv"))
    sl("sensorlogger_zero_byte_location", "bundle.empty_file",
       lambda r: (r / "Location.csv").write_bytes(b""))
    sl("sensorlogger_utf16_location", "bundle.bad_encoding",
       lambda r: (r / "Location.csv").write_bytes(
           codecs.BOM_UTF16_LE + (r / "Location.csv").read_text().encode("utf-16-le")), "encoding")
    sl("sensorlogger_binary_orientation", "bundle.bad_encoding",
       lambda r: (r / "Orientation.csv").write_bytes(bytes(range(256)) * 8), "encoding")
    sl("sensorlogger_utf16_metadata", "bundle.bad_encoding",
       lambda r: (r / "Metadata.csv").write_bytes(
           (r / "Metadata.csv").read_text().encode("utf-16")), "encoding")
    sl("sensorlogger_yaw_in_degrees", "orientation.wrong_unit",
       lambda r: _map_column(r / "Orientation.csv", ("yaw",), lambda v: 28.6), "units")
    sl("sensorlogger_accel_in_g", "accel.wrong_unit",
       lambda r: _map_column(r / "TotalAcceleration.csv", ("x", "y", "z"), lambda v: v / 9.80665),
       "units")
    sl("sensorlogger_gyro_in_deg_per_s", "gyro.wrong_unit",
       lambda r: _map_column(r / "Gyroscope.csv", ("z",), lambda v: v * 57.2958), "units")
    sl("sensorlogger_lat_91", "gnss.lat_out_of_range",
       lambda r: _set_cell(r / "Location.csv", 4, "latitude", "91.0"))
    sl("sensorlogger_lat_damaged_everywhere", "gnss.empty",
       lambda r: _map_column(r / "Location.csv", ("latitude",), lambda v: float("nan")))
    def seconds(r: Path) -> None:  # time in seconds where nanoseconds are expected: 1970
        rows = _rows(r / "Location.csv")
        for row in rows[1:]:
            row[0] = str(int(row[0]) // 10**9)
        _write_rows(r / "Location.csv", rows)
    sl("sensorlogger_times_in_1970", "gnss.time_out_of_range", seconds, "time")


# ---------------------------------------------------------------- inputs that must pass


def make_accepted(out_dir: Path) -> list[Case]:
    """Inputs that must be *accepted* (exit 0); ``expected_code`` is a warning they must
    carry, or ``""``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    cases: list[Case] = []

    def mixed_endings(b: Path) -> None:
        for name in ("gnss.csv", "orientation.csv", "frames.csv"):
            lines = (b / name).read_text().splitlines()
            ends = ["\r\n", "\n", "\r\n", "\n", "\n"]
            (b / name).write_bytes("".join(line + ends[i % 5] for i, line in
                                           enumerate(lines)).encode())
    b = _copy(out_dir, "mixed_line_endings")
    mixed_endings(b)
    cases.append(Case("mixed_line_endings", b, "", kind="encoding"))
    b = _copy(out_dir, "utf8_bom")
    for name in ("gnss.csv", "manifest.json", "intrinsics.json"):
        (b / name).write_bytes(codecs.BOM_UTF8 + (b / name).read_bytes())
    cases.append(Case("utf8_bom", b, "", kind="encoding"))
    cases.append(Case("zip_with_top_folder", zip_dir(EXAMPLE, out_dir / "top.zip", "session/"),
                      "", kind="zip"))
    b = _copy(out_dir, "symlink_inside_bundle")
    (b / "frames" / "000003.png").unlink()
    os.symlink(b / "frames" / "000002.png", b / "frames" / "000003.png")
    cases.append(Case("symlink_inside_bundle", b, "", upload=False, kind="files"))
    lines = _edit_log(_log_lines(), "Fix", "AltitudeMeters", lambda v: "-29co.199999", only=2)
    p = _write_log(out_dir / "gnsslogger_damaged_altitude.txt", lines)
    cases.append(Case("gnsslogger_damaged_optional_altitude", p, "gnsslogger.damaged_value",
                      kind="gnsslogger"))
    root = write_sensorlogger(out_dir / "sensorlogger_damaged_altitude")
    _set_cell(root / "Location.csv", 2, "altitude", "-29co.199999")
    cases.append(Case("sensorlogger_damaged_optional_altitude", root, "csv.bad_value",
                      kind="sensorlogger"))
    root = write_sensorlogger(out_dir / "sensorlogger_short_orientation_row")
    rows = _rows(root / "Orientation.csv")  # roll, pitch, yaw (optional) cut off one line
    rows[4] = rows[4][:6]
    _write_rows(root / "Orientation.csv", rows)
    cases.append(Case("sensorlogger_short_orientation_row", root, "csv.short_row",
                      kind="sensorlogger"))
    b = sensorlogger_bundle(out_dir / "sensorlogger_bundle")  # as uploaded: a manifest
    cases.append(Case("sensorlogger_bundle", b, "", kind="sensorlogger"))
    return cases
