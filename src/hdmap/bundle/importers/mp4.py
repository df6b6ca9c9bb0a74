"""The parts of an MP4 (ISO/IEC 14496-12) that an importer needs: the tracks' sample tables.

Only the ``moov`` box is read (seeking over ``mdat``, however large); a track's samples are
then read one by one at their offsets (``stsz``/``stz2``, ``stsc``, ``stco``/``co64``), and
timed by ``stts`` in the track's ``mdhd`` timescale. Edit lists (``elst``) are not applied:
sample times are media times from the start of the track. Every failure is a
:class:`BundleError` with an ``import.mp4_*`` code.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import numpy as np

from hdmap.bundle.model import I64
from hdmap.bundle.validate import PLAUSIBLE_T_NS
from hdmap.errors import BundleError, Problem

CONTAINERS = {"moov", "trak", "mdia", "minf", "stbl", "udta", "edts", "dinf"}
MAX_MOOV_BYTES = 512 * 1024 * 1024  # a 10-hour clip's index is tens of MB
MP4_SUFFIXES = (".mp4", ".mov", ".360", ".lrv")
MP4_EPOCH_TO_UNIX_S = 2_082_844_800  # 1904-01-01 -> 1970-01-01
Y2100_UNIX_S = PLAUSIBLE_T_NS[1] // 10**9


def mp4_error(code: str, message: str, path: Path, hint: str) -> BundleError:
    return BundleError(Problem(f"import.{code}", message, file=str(path), hint=hint))


def truncated(path: Path, what: str) -> BundleError:
    return mp4_error("mp4_truncated", f"the file ends {what}", path,
                     "the recording was cut off (battery, card removed); copy it again, or "
                     "repair it (e.g. with untrunc and a good clip of the same camera)")


@dataclass(frozen=True, slots=True)
class Box:
    type: str
    start: int  # offset of the payload in the buffer or file
    end: int


def iter_boxes(buf: bytes, start: int, end: int, path: Path) -> Iterator[Box]:
    """The boxes in ``buf[start:end]``; :func:`truncated` if one runs past ``end``."""
    pos = start
    while pos + 8 <= end:
        size, kind = struct.unpack_from(">I4s", buf, pos)
        header = 8
        if size == 1:
            if pos + 16 > end:
                raise truncated(path, f"inside a box header at byte {pos}")
            size = struct.unpack_from(">Q", buf, pos + 8)[0]
            header = 16
        elif size == 0:
            size = end - pos
        if size < header or pos + size > end:
            raise truncated(path, f"inside the '{_name(kind)}' box at byte {pos}")
        yield Box(_name(kind), pos + header, pos + size)
        pos += size


def _name(kind: bytes) -> str:
    return kind.decode("latin-1")


def find(buf: bytes, box: Box, path: Path, *names: str) -> Box | None:
    """The first box along ``names`` inside ``box``."""
    cur: Box | None = box
    for n in names:
        assert cur is not None
        cur = next((b for b in iter_boxes(buf, cur.start, cur.end, path) if b.type == n), None)
        if cur is None:
            return None
    return cur


def top_level(f: BinaryIO, path: Path) -> Iterator[tuple[str, int, int, int]]:
    """``(type, offset, header size, size)`` of each top-level box, seeking over payloads;
    :class:`BundleError` where the file is no MP4 or a box runs past its end."""
    f.seek(0, 2)
    file_size = f.tell()
    pos, first = 0, True
    while pos + 8 <= file_size:
        f.seek(pos)
        head = f.read(16)
        size, kind = struct.unpack_from(">I4s", head)
        header = 8
        if size == 1 and len(head) >= 16:
            size, header = struct.unpack_from(">Q", head, 8)[0], 16
        elif size == 0:
            size = file_size - pos
        name = _name(kind)
        if first and name not in ("ftyp", "wide", "free", "mdat", "moov", "skip", "uuid"):
            raise mp4_error("mp4_unreadable", "not an MP4 or MOV file (no ftyp box)", path,
                            "pass the camera's original .MP4 file")
        first = False
        if size < header:
            raise mp4_error("mp4_unreadable", f"box '{name}' at byte {pos} has size {size}",
                            path, "the file is damaged; copy it from the camera again")
        if pos + size > file_size:
            raise truncated(path, f"inside the '{name}' box at byte {pos} ({pos + size} bytes "
                            f"declared, {file_size} present) before the moov index")
        yield name, pos, header, size
        pos += size


def read_moov(f: BinaryIO, path: Path) -> tuple[bytes, Box]:
    """The ``moov`` box's bytes, seeking over every other top-level box."""
    for name, pos, header, size in top_level(f, path):
        if name == "moov":
            if size > MAX_MOOV_BYTES:
                raise mp4_error("mp4_unreadable", f"moov box of {size} bytes", path,
                                "the file is damaged or not a camera recording")
            f.seek(pos)
            buf = f.read(size)
            return buf, Box("moov", header, size)
    raise truncated(path, "without a moov index (the recording was not closed)")


def read_top_level(path: Path, name: str, max_bytes: int) -> list[bytes]:
    """The payloads of every top-level box ``name`` no larger than ``max_bytes`` (BlackVue's
    ``free`` box with the GPS log, not a padding ``free`` of GBs)."""
    out: list[bytes] = []
    try:
        with path.open("rb") as f:
            for kind, pos, header, size in list(top_level(f, path)):
                if kind == name and size <= max_bytes:
                    f.seek(pos + header)
                    out.append(f.read(size - header))
    except OSError as exc:
        raise mp4_error("unreadable", f"cannot read the file ({exc.strerror})", path,
                        "check the file and its permissions") from exc
    return out


@dataclass(slots=True)
class Track:
    """One ``trak``: its handler, sample entry, and every sample's offset, size and time."""

    handler: str
    entry: str  # the first sample entry's four-character code (avc1, hvc1, gpmd, camm, ...)
    timescale: int
    offsets: I64
    sizes: I64
    start: I64  # decode time of each sample, in timescale units
    duration: I64
    width: int = 0  # visual sample entries only
    height: int = 0
    entry_bytes: bytes = field(default=b"", repr=False)

    def __len__(self) -> int:
        return int(self.offsets.shape[0])

    def start_ns(self) -> I64:
        return _to_ns(self.start, self.timescale)

    def duration_ns(self) -> I64:
        return _to_ns(self.duration, self.timescale)


def _to_ns(ticks: I64, timescale: int) -> I64:
    whole, rest = np.divmod(ticks, timescale)
    return np.asarray(whole * 10**9 + (rest * 10**9) // timescale, dtype=np.int64)


def _full(buf: bytes, box: Box) -> tuple[int, int]:
    """(version, payload start after the version/flags word) of a full box."""
    return buf[box.start], box.start + 4


def _array(buf: bytes, start: int, count: int, dtype: str, path: Path, box: Box) -> I64:
    n_bytes = count * np.dtype(dtype).itemsize
    if start + n_bytes > box.end:
        raise mp4_error("mp4_unreadable", f"'{box.type}' table of {count} entries does not fit "
                        "its box", path, "the file is damaged; copy it from the camera again")
    return np.frombuffer(buf, dtype=dtype, count=count, offset=start).astype(np.int64)


def _sample_sizes(buf: bytes, stbl: Box, path: Path) -> I64:
    stsz = find(buf, stbl, path, "stsz")
    if stsz is not None:
        _, p = _full(buf, stsz)
        fixed, count = struct.unpack_from(">II", buf, p)
        if fixed:
            return np.full(count, fixed, dtype=np.int64)
        return _array(buf, p + 8, count, ">u4", path, stsz)
    stz2 = find(buf, stbl, path, "stz2")
    if stz2 is None:
        raise mp4_error("mp4_unreadable", "a track has no sample size table (stsz)", path,
                        "the file is damaged; copy it from the camera again")
    _, p = _full(buf, stz2)
    bits, count = buf[p + 3], struct.unpack_from(">I", buf, p + 4)[0]
    if bits == 16:
        return _array(buf, p + 8, count, ">u2", path, stz2)
    if bits == 8:
        return _array(buf, p + 8, count, "u1", path, stz2)
    raw = _array(buf, p + 8, (count + 1) // 2, "u1", path, stz2)
    return np.stack([raw >> 4, raw & 15], axis=1).reshape(-1)[:count]


def _chunk_offsets(buf: bytes, stbl: Box, path: Path) -> I64:
    for name, dtype in (("stco", ">u4"), ("co64", ">u8")):
        box = find(buf, stbl, path, name)
        if box is not None:
            _, p = _full(buf, box)
            return _array(buf, p + 4, struct.unpack_from(">I", buf, p)[0], dtype, path, box)
    raise mp4_error("mp4_unreadable", "a track has no chunk offset table (stco/co64)", path,
                    "the file is damaged; copy it from the camera again")


def _table(buf: bytes, stbl: Box, name: str, width: int, path: Path) -> I64:
    box = find(buf, stbl, path, name)
    if box is None:
        raise mp4_error("mp4_unreadable", f"a track has no '{name}' table", path,
                        "the file is damaged; copy it from the camera again")
    _, p = _full(buf, box)
    count = struct.unpack_from(">I", buf, p)[0]
    return _array(buf, p + 4, count * width, ">u4", path, box).reshape(count, width)


def sample_offsets(sizes: I64, chunks: I64, stsc: I64) -> I64:
    """Each sample's file offset from the chunk offsets and ``stsc`` (first_chunk 1-based,
    samples_per_chunk, description index)."""
    n_chunks = len(chunks)
    per_chunk = np.zeros(n_chunks, dtype=np.int64)
    for i, (first, count, _) in enumerate(stsc):
        last = stsc[i + 1][0] - 1 if i + 1 < len(stsc) else n_chunks
        per_chunk[first - 1:last] = count
    chunk_of = np.repeat(np.arange(n_chunks), per_chunk)[: len(sizes)]
    if len(chunk_of) < len(sizes):
        raise ValueError("the chunk table holds fewer samples than the size table")
    first_in_chunk = np.concatenate([[0], np.cumsum(per_chunk)[:-1]])
    cum = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    within = cum - cum[first_in_chunk[chunk_of]]
    return np.asarray(chunks[chunk_of] + within, dtype=np.int64)


def read_track(buf: bytes, trak: Box, path: Path) -> Track | None:
    """The track in ``trak``; None if it has no media (no ``mdia``/``stbl``)."""
    hdlr, mdhd = find(buf, trak, path, "mdia", "hdlr"), find(buf, trak, path, "mdia", "mdhd")
    stbl = find(buf, trak, path, "mdia", "minf", "stbl")
    if hdlr is None or mdhd is None or stbl is None:
        return None
    handler = _name(buf[hdlr.start + 8:hdlr.start + 12])
    version, p = _full(buf, mdhd)
    timescale = struct.unpack_from(">I", buf, p + (16 if version == 1 else 8))[0]
    stsd = find(buf, stbl, path, "stsd")
    entry, entry_bytes, width, height = "", b"", 0, 0
    if stsd is not None:
        first = next(iter_boxes(buf, stsd.start + 8, stsd.end, path), None)
        if first is not None:
            entry, entry_bytes = first.type, buf[first.start:first.end]
            if handler == "vide" and len(entry_bytes) >= 28:
                width, height = struct.unpack_from(">HH", entry_bytes, 24)
    if timescale == 0:
        raise mp4_error("mp4_unreadable", f"the '{handler}' track has timescale 0", path,
                        "the file is damaged; copy it from the camera again")
    sizes = _sample_sizes(buf, stbl, path)
    stts = _table(buf, stbl, "stts", 2, path)
    durations = np.repeat(stts[:, 1], stts[:, 0])[: len(sizes)]
    if len(durations) < len(sizes):
        durations = np.concatenate([durations, np.zeros(len(sizes) - len(durations), np.int64)])
    try:
        offsets = sample_offsets(sizes, _chunk_offsets(buf, stbl, path),
                                 _table(buf, stbl, "stsc", 3, path))
    except ValueError as exc:
        raise mp4_error("mp4_unreadable", f"the '{handler}' track's tables disagree: {exc}",
                        path, "the file is damaged; copy it from the camera again") from exc
    start = np.concatenate([[0], np.cumsum(durations)[:-1]]).astype(np.int64)
    return Track(handler=handler, entry=entry, timescale=int(timescale), offsets=offsets,
                 sizes=sizes, start=start, duration=durations.astype(np.int64), width=width,
                 height=height, entry_bytes=entry_bytes)


@dataclass(slots=True)
class Movie:
    path: Path
    size: int
    tracks: list[Track]
    udta: dict[str, bytes]  # moov/udta children by type (GoPro's GPMF, FIRM, ...)
    creation_unix_s: int | None = None  # mvhd creation_time (UTC by the standard), if set

    def track(self, entry: str) -> Track | None:
        return next((t for t in self.tracks if t.entry == entry), None)

    def video(self) -> Track | None:
        return next((t for t in self.tracks if t.handler == "vide" and len(t)), None)


def open_movie(path: Path) -> Movie:
    """Read ``path``'s ``moov``: every track's sample table, and ``udta``."""
    try:
        with path.open("rb") as f:
            buf, moov = read_moov(f, path)
            f.seek(0, 2)
            size = f.tell()
    except OSError as exc:
        raise mp4_error("unreadable", f"cannot read the file ({exc.strerror})", path,
                        "check the file and its permissions") from exc
    tracks = [t for b in iter_boxes(buf, moov.start, moov.end, path) if b.type == "trak"
              for t in [read_track(buf, b, path)] if t is not None]
    udta = {b.type: buf[b.start:b.end]
            for u in iter_boxes(buf, moov.start, moov.end, path) if u.type == "udta"
            for b in iter_boxes(buf, u.start, u.end, path)}
    return Movie(path=path, size=size, tracks=tracks, udta=udta,
                 creation_unix_s=_creation(buf, moov, path))


def movie_model(movie: Movie, default: str) -> str:
    """The camera model in ``moov/udta`` (``\xa9mod``, else ``\xa9mak``), else ``default``."""
    for key in ("\xa9mod", "\xa9mak"):
        raw = movie.udta.get(key, b"")
        if len(raw) > 4:  # QuickTime text: uint16 size, uint16 language, text
            return raw[4:].decode("utf-8", "replace").strip("\0 ") or default
    return default


def duration_ns(track: Track) -> int:
    """From the first sample's start to the last sample's end."""
    return int(track.duration.sum() * 10**9 // track.timescale) if len(track) else 0


def _creation(buf: bytes, moov: Box, path: Path) -> int | None:
    mvhd = find(buf, moov, path, "mvhd")
    if mvhd is None or mvhd.end - mvhd.start < 12:
        return None
    version, p = _full(buf, mvhd)
    t = struct.unpack_from(">Q" if version == 1 else ">I", buf, p)[0]
    unix_s = int(t) - MP4_EPOCH_TO_UNIX_S
    return unix_s if 0 < unix_s < Y2100_UNIX_S else None  # past 2100: not a clock that was set


def read_samples(movie: Movie, track: Track) -> Iterator[tuple[int, bytes]]:
    """``(index, bytes)`` of each sample of ``track``, read at its offset (never the rest of
    ``mdat``); :func:`truncated` when a sample lies past the end of the file."""
    ends = track.offsets + track.sizes
    if len(track) and int(ends.max()) > movie.size:
        raise truncated(movie.path, f"before the '{track.entry}' samples do (the index names "
                        f"bytes up to {int(ends.max())}, the file has {movie.size})")
    with movie.path.open("rb") as f:
        for i in range(len(track)):
            f.seek(int(track.offsets[i]))
            yield i, f.read(int(track.sizes[i]))
