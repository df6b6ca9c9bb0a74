"""Hand-made MP4 files for the importer tests, written from ISO/IEC 14496-12 (box = 32-bit
size + four-character type; full boxes add version and flags; ``stbl`` tables as the standard
lays them out), GoPro's GPMF KLV layout (gpmf-parser README: key, type, structure size,
repeat, big-endian payload padded to 32 bits) and Google's CAMM packet layout (little-endian).

:func:`add_track` appends a telemetry track to a real video (OpenCV writes ``moov`` last);
:func:`sparse_movie` writes a movie whose ``mdat`` is a hole of any size (a long clip's
layout without its bytes).
"""

from __future__ import annotations

import itertools
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from pathlib import Path

import cv2
import numpy as np


def box(kind: str, *payload: bytes) -> bytes:
    body = b"".join(payload)
    return struct.pack(">I4s", 8 + len(body), kind.encode("latin-1")) + body


def full(kind: str, version: int, *payload: bytes) -> bytes:
    return box(kind, struct.pack(">I", version << 24), *payload)


# ---- GPMF ----------------------------------------------------------------------------------

def klv(key: str, type_char: str, size: int, repeat: int, data: bytes) -> bytes:
    assert len(data) == size * repeat, (key, len(data), size, repeat)
    pad = (-len(data)) % 4
    return (key.encode() + type_char.encode("latin-1") + struct.pack(">BH", size, repeat)
            + data + b"\0" * pad)


def nest(key: str, *items: bytes) -> bytes:
    body = b"".join(items)
    return klv(key, "\0", 4, len(body) // 4, body)


def ints(key: str, fmt: str, rows: Sequence[Sequence[int]]) -> bytes:
    """A numeric KLV of big-endian ``fmt`` values (``l``, ``s``, ``L``...), one row a sample."""
    width = struct.calcsize(">" + fmt)
    data = b"".join(struct.pack(">" + fmt * len(r), *r) for r in rows)
    type_char = {"h": "s", "H": "S"}.get(fmt, fmt)  # struct's 16-bit codes -> GPMF's
    return klv(key, type_char, width * len(rows[0]), len(rows), data)


def chars(key: str, value: str) -> bytes:
    return klv(key, "c", 1, len(value), value.encode())


def gopro_second(t0: datetime, second: int, fixes: int = 10, fix: int = 3,
                 lens: str | None = None) -> bytes:
    """One second (from ``t0``) of a GoPro's GPMF: GPS5 driving north at 10 m/s from 48.1 N
    11.5 E (GPSU, GPSF, GPSP 150, GPSA MSLV), 200 ACCL and 400 GYRO samples (ORIN ZXY)."""
    lat0 = 48.1 + second * 10 / 111_200
    rows = [[round((lat0 + i / fixes * 10 / 111_200) * 1e7), 115_000_000, 520_123, 10_000,
             1_000] for i in range(fixes)]
    gpsu = (t0 + timedelta(seconds=second)).strftime("%y%m%d%H%M%S") + ".000"
    gps = nest("STRM", chars("STNM", "GPS (Lat., Long., Alt., 2D, 3D speed)"),
               ints("GPSF", "L", [[fix]]), klv("GPSU", "U", 16, 1, gpsu.encode()),
               ints("GPSP", "H", [[150]]), klv("GPSA", "F", 4, 1, b"MSLV"),
               ints("SCAL", "l", [[10_000_000], [10_000_000], [1000], [1000], [100]]),
               ints("GPS5", "l", rows))
    # camera upright and still: ACCL channels Z,X,Y = 9.81 up, gyro turning about Z (up)
    accl = nest("STRM", ints("SCAL", "h", [[418]]), chars("ORIN", "ZXY"),
                ints("ACCL", "h", [[4101, 0, 0]] * 200))
    gyro = nest("STRM", ints("SCAL", "h", [[1000]]), chars("ORIN", "ZXY"),
                ints("GYRO", "h", [[100, 0, 0]] * 400))
    dev = [ints("DVID", "L", [[1]]), chars("DVNM", "HERO9 Black"), gps, accl, gyro]
    if lens:
        dev.append(chars("VFOV", lens))
    return nest("DEVC", *dev)


# ---- CAMM ----------------------------------------------------------------------------------

CAMM_LAYOUT = {0: "<3f", 2: "<3f", 3: "<3f", 5: "<3d", 6: "<didd7f", 7: "<3f"}


def camm_packet(kind: int, *values: float) -> bytes:
    """One CAMM sample: uint16 reserved 0, uint16 type, the type's fields (little-endian)."""
    return struct.pack("<HH", 0, kind) + struct.pack(CAMM_LAYOUT[kind], *values)


def camm_drive(t0_unix_s: float, seconds: int, time_field: str = "gps") -> list[
        tuple[int, bytes]]:
    """``(media ms, packet)`` of a drive east at 10 m/s from 48.1 N 11.5 E: accel and gyro at
    100 Hz, type 6 GPS at 10 Hz (``time_gps_epoch`` as GPS time, ``"unix"`` or ``"unix_ms"``)."""
    out = []
    for k in range(seconds * 100):
        out.append((k * 10, camm_packet(3, 0.1, -9.81, 0.2)))
        out.append((k * 10 + 3, camm_packet(2, 0.0, 0.01, 0.0)))
        if k % 10 == 0:
            t = t0_unix_s + k / 100
            stamp = {"unix": t, "unix_ms": t * 1000}.get(time_field, t - 315_964_800 + 18)
            lon = 11.5 + k / 100 * 10 / 74_300
            out.append((k * 10 + 6, camm_packet(6, stamp, 3, 48.1, lon, 520.5, 3.5, 5.0, 10.0,
                                                0.0, 0.0, 0.5)))
    return out


def camm_track(timed: list[tuple[int, bytes]]) -> tuple[TrackSpec, list[bytes]]:
    times = [t for t, _ in timed]
    durations = [b - a for a, b in itertools.pairwise(times)] + [10]
    return TrackSpec("meta", sample_entry("camm"), 1000, durations, []), [p for _, p in timed]


# ---- MP4 -----------------------------------------------------------------------------------

@dataclass
class TrackSpec:
    handler: str  # 'meta', 'vide', 'camm'
    entry: bytes  # the sample entry box (stsd's child)
    timescale: int
    durations: list[int]  # one per sample, in timescale units
    sizes: list[int]
    offsets: list[int] = field(default_factory=list)
    co64: bool = False


def sample_entry(fourcc: str, extra: bytes = b"") -> bytes:
    return box(fourcc, b"\0" * 6, struct.pack(">H", 1), extra)


def visual_entry(fourcc: str, width: int, height: int) -> bytes:
    return box(fourcc, b"\0" * 6, struct.pack(">H", 1), b"\0" * 16,
               struct.pack(">HH", width, height), b"\0" * 50)


def stbl(t: TrackSpec) -> bytes:
    runs: list[list[int]] = []
    for d in t.durations:
        if runs and runs[-1][1] == d:
            runs[-1][0] += 1
        else:
            runs.append([1, d])
    stts = full("stts", 0, struct.pack(">I", len(runs)),
                *(struct.pack(">II", n, d) for n, d in runs))
    stsc = full("stsc", 0, struct.pack(">I", 1), struct.pack(">III", 1, 1, 1))  # 1 per chunk
    stsz = full("stsz", 0, struct.pack(">II", 0, len(t.sizes)),
                *(struct.pack(">I", s) for s in t.sizes))
    fmt = ">Q" if t.co64 else ">I"
    stco = full("co64" if t.co64 else "stco", 0, struct.pack(">I", len(t.offsets)),
                *(struct.pack(fmt, o) for o in t.offsets))
    stsd = full("stsd", 0, struct.pack(">I", 1), t.entry)
    return box("stbl", stsd, stts, stsc, stsz, stco)


def trak(t: TrackSpec, track_id: int) -> bytes:
    total = sum(t.durations)
    tkhd = full("tkhd", 0, struct.pack(">IIIII", 0, 0, track_id, 0, total), b"\0" * 60)
    mdhd = full("mdhd", 0, struct.pack(">IIII", 0, 0, t.timescale, total), b"\0" * 4)
    hdlr = full("hdlr", 0, b"\0" * 4, t.handler.encode(), b"\0" * 12, b"telemetry\0")
    dref = full("dref", 0, struct.pack(">I", 1), box("url ", struct.pack(">I", 1)))  # self
    minf = box("minf", box("dinf", dref), stbl(t))
    return box("trak", tkhd, box("mdia", mdhd, hdlr, minf))


def top_boxes(data: bytes) -> list[tuple[str, int, int]]:
    out, pos = [], 0
    while pos < len(data):
        size, kind = struct.unpack_from(">I4s", data, pos)
        out.append((kind.decode(), pos, size))
        pos += size
    return out


def add_track(video: Path, out: Path, spec: TrackSpec, samples: list[bytes],
              udta: bytes = b"", creation_unix_s: int | None = None) -> Path:
    """``video`` (moov last) plus a track of ``samples`` in a second ``mdat``; with
    ``creation_unix_s``, mvhd's creation time set (seconds since 1904)."""
    data = video.read_bytes()
    moov = next(b for b in top_boxes(data) if b[0] == "moov")
    assert moov[1] + moov[2] == len(data), "moov must be the last box"
    head = data[:moov[1]]
    mdat_start = len(head) + 8
    spec.offsets = list(np.cumsum([0, *[len(s) for s in samples[:-1]]]) + mdat_start)
    spec.sizes = [len(s) for s in samples]
    children = bytearray(data[moov[1] + 8:moov[1] + moov[2]])
    if creation_unix_s is not None:
        set_creation(children, creation_unix_s)
    new_moov = box("moov", bytes(children), trak(spec, 9), box("udta", udta) if udta else b"")
    out.write_bytes(head + box("mdat", *samples) + new_moov)
    return out


def set_creation(moov_children: bytearray, creation_unix_s: int) -> None:
    """Set a version 0 ``mvhd``'s creation time (seconds since 1904) in ``moov``'s bytes."""
    at = moov_children.index(b"mvhd") + 4
    assert moov_children[at] == 0, "version 0 mvhd"
    struct.pack_into(">I", moov_children, at + 4, creation_unix_s + 2_082_844_800)


def with_creation(video: Path, out: Path, creation_unix_s: int) -> Path:
    """``video`` (moov last) with its ``mvhd`` creation time set."""
    data = bytearray(video.read_bytes())
    moov = next(b for b in top_boxes(bytes(data)) if b[0] == "moov")
    children = data[moov[1]:]
    set_creation(children, creation_unix_s)
    out.write_bytes(bytes(data[:moov[1]]) + bytes(children))
    return out


def insert_top_box(video: Path, out: Path, extra: bytes) -> Path:
    """``video`` with the box ``extra`` inserted right after ``ftyp`` (where BlackVue keeps
    its ``free`` box), every ``stco`` chunk offset moved by its size."""
    data = video.read_bytes()
    boxes = top_boxes(data)
    ftyp = next(b for b in boxes if b[0] == "ftyp")
    moov = next(b for b in boxes if b[0] == "moov")
    at = ftyp[1] + ftyp[2]
    assert moov[1] > at, "moov must follow ftyp"
    body = bytearray(data[moov[1]:moov[1] + moov[2]])
    assert b"co64" not in body
    pos = body.find(b"stco")
    while pos >= 0:
        count = struct.unpack_from(">I", body, pos + 8)[0]
        for k in range(count):
            off = pos + 12 + 4 * k
            struct.pack_into(">I", body, off, struct.unpack_from(">I", body, off)[0] + len(extra))
        pos = body.find(b"stco", pos + 12 + 4 * count)
    out.write_bytes(data[:at] + extra + data[at:moov[1]] + bytes(body) + data[moov[1] + moov[2]:])
    return out


# ---- NMEA and GPX --------------------------------------------------------------------------

def nmea(body: str) -> str:
    """``$body*hh`` with its checksum (the XOR of the body's characters)."""
    x = 0
    for ch in body.encode():
        x ^= ch
    return f"${body}*{x:02X}"


def _dm(deg: float, width: int, hemis: str) -> tuple[str, str]:
    a = abs(deg)
    d = int(a)
    return f"{d:0{width}d}{(a - d) * 60:09.6f}", hemis[0] if deg >= 0 else hemis[1]


def rmc(t: datetime, lat: float, lon: float, speed_kn: float = 19.438, course: float = 0.0,
        status: str = "A", talker: str = "GP") -> str:
    la, ns_ = _dm(lat, 2, "NS")
    lo, ew = _dm(lon, 3, "EW")
    return nmea(f"{talker}RMC,{t:%H%M%S}.{t.microsecond // 10_000:02d},{status},{la},{ns_},"
                f"{lo},{ew},{speed_kn:.3f},{course:.1f},{t:%d%m%y},,,A")


def gga(t: datetime, lat: float, lon: float, alt_msl: float = 520.0, sep: float = 47.5,
        hdop: float = 0.9, quality: int = 1, talker: str = "GP") -> str:
    la, ns_ = _dm(lat, 2, "NS")
    lo, ew = _dm(lon, 3, "EW")
    return nmea(f"{talker}GGA,{t:%H%M%S}.{t.microsecond // 10_000:02d},{la},{ns_},{lo},{ew},"
                f"{quality},09,{hdop:.1f},{alt_msl:.1f},M,{sep:.1f},M,,")


def drive_north(t0: datetime, seconds: float, hz: float = 1.0, start_s: float = 0.0,
                ) -> list[tuple[datetime, float, float]]:
    """``(UTC time, lat, lon)`` of a drive north at 10 m/s from 48.1 N 11.5 E."""
    n = round(seconds * hz) + 1
    return [(t0 + timedelta(seconds=start_s + k / hz),
             48.1 + (start_s + k / hz) * 10 / 111_200, 11.5) for k in range(n)]


def gpx(points: list[tuple[datetime, float, float]], ele: float = 520.0, zone: str = "Z",
        ) -> str:
    """A GPX 1.1 track of ``points`` (times written in UTC, or shifted to ``zone`` +hh:mm)."""
    shift = timedelta(0)
    if zone != "Z":
        sign = -1 if zone[0] == "-" else 1
        shift = sign * timedelta(hours=int(zone[1:3]), minutes=int(zone[4:6]))
    rows = "\n".join(
        f'<trkpt lat="{lat:.9f}" lon="{lon:.9f}"><ele>{ele:.2f}</ele>'
        f"<time>{(t + shift).strftime('%Y-%m-%dT%H:%M:%S.%f')[:-3]}{zone}</time>"
        "<hdop>0.8</hdop></trkpt>" for t, lat, lon in points)
    return ('<?xml version="1.0" encoding="UTF-8"?>\n<gpx version="1.1" creator="hdmap tests" '
            'xmlns="http://www.topografix.com/GPX/1/1"><trk><name>drive</name><trkseg>\n'
            f"{rows}\n</trkseg></trk></gpx>\n")


def blackvue_free(lines: list[str], model: str = "DR900X Plus") -> bytes:
    """BlackVue's top-level ``free`` box: ``gps `` (the ``[camera ms]$...`` lines), ``3gf ``
    (accelerometer records: uint32 ms, 3 x int16; not read by hdmap) and ``cprt`` (the model
    as JSON)."""
    cprt = (' {"model":"' + model + '","ver":0.918,"lang":"English","direct":1,"GPS":1}'
            ).encode()
    gps = "".join(line + "\r\n" for line in lines).encode() + b"\0" * 16
    acc = b"".join(struct.pack(">I3h", k * 100, 0, 0, 100) for k in range(10))
    return box("free", box("gps ", gps), box("3gf ", acc), box("cprt", cprt))


def write_video(path: Path, n_frames: int, fps: float = 30.0,
                size: tuple[int, int] = (64, 48)) -> Path:
    w = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"mp4v"), fps, size)
    for i in range(n_frames):
        w.write(np.full((size[1], size[0], 3), (i * 7) % 256, np.uint8))
    w.release()
    return path


def sparse_movie(out: Path, mdat_bytes: int, tracks: list[tuple[TrackSpec, list[bytes] | None]],
                 extra: bytes = b"", creation_unix_s: int = 0) -> Path:
    """``ftyp`` (+ the top-level boxes ``extra``), one 64-bit ``mdat`` of ``mdat_bytes`` (a hole
    where a track has no sample bytes), ``moov`` (``mvhd`` with ``creation_unix_s`` if not 0).
    Samples given are laid out at the end of the ``mdat``."""
    ftyp = box("ftyp", b"isom", struct.pack(">I", 512), b"isommp41") + extra
    start = len(ftyp) + 16
    tail = [s for _, samples in tracks if samples for s in samples]
    tail_at = start + mdat_bytes - sum(len(s) for s in tail)
    cursor, hole = tail_at, start
    for spec, samples in tracks:
        spec.co64 = True
        if samples:
            spec.offsets = list(np.cumsum([0, *[len(s) for s in samples[:-1]]]) + cursor)
            spec.sizes = [len(s) for s in samples]
            cursor += sum(spec.sizes)
        else:
            spec.offsets = list(np.cumsum([0, *spec.sizes[:-1]]) + hole)
            hole += sum(spec.sizes)
            assert hole <= tail_at, "the hole's samples overlap the written ones"
    created = creation_unix_s + 2_082_844_800 if creation_unix_s else 0
    moov = box("moov", full("mvhd", 0, struct.pack(">I", created), b"\0" * 92),
               *(trak(spec, i + 1) for i, (spec, _) in enumerate(tracks)))
    with out.open("wb") as f:
        f.write(ftyp)
        f.write(struct.pack(">I4sQ", 1, b"mdat", 16 + mdat_bytes))
        f.seek(tail_at)
        f.write(b"".join(tail))
        f.seek(start + mdat_bytes)
        f.write(moov)
    return out
