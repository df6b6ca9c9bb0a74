"""Zip members inflated as a stream, never past what the archive declares.

``zipfile``'s own ``read()`` asks zlib for up to 2 GiB at once and bzip2 / LZMA for all they
hold: a member that declares 600 bytes and inflates to 1 GiB is 1 GiB in memory before its
CRC is found wrong. Here the member's compressed bytes are read 64 KiB at a time and inflated
1 MiB at a time; a member that inflates past its declared size, or past the bundle's
inflation budget (``Limits.max_uncompressed_bytes``, ``HDMAP_MAX_INFLATED_BYTES``), stops
there with ``zip.bad_member`` / ``zip.too_large``. Memory stays a few MiB whatever a member
claims.

:func:`inflation_problems` judges the declared sizes before anything is read: the total
against the budget, and the ratio of each entry over ``RATIO_MIN_BYTES`` and of the whole
archive against ``Limits.max_zip_ratio`` (a thousand entries of 1 MB of zeros are a bomb too).
"""

from __future__ import annotations

import bz2
import copy
import lzma
import struct
import zipfile
import zlib
from collections.abc import Iterator
from typing import Any, Protocol

from hdmap.bundle.textcheck import quoted
from hdmap.errors import BundleError, Problem

READ_BYTES = 64 * 1024  # compressed bytes per read
OUT_BYTES = 1024 * 1024  # inflated bytes per step
#: entries smaller than this are not judged by their own ratio (a 2 KB JSON of spaces, a
#: 1 MB header line or a zero-filled PNG, which have codes of their own: they inflate as a
#: bounded stream, so only their content is wrong)
RATIO_MIN_BYTES = 1_000_000
#: nor is an archive that inflates to less than this as a whole (1,024 entries of 1 MB of
#: zeros, 1 GB, are a bomb; a bundle of a few small compressible files is not)
ARCHIVE_RATIO_MIN_BYTES = 64 * 1024 * 1024


class _Inflater(Protocol):
    def step(self, data: bytes) -> bytes: ...

    def more(self) -> bytes: ...

    @property
    def done(self) -> bool: ...


class _Stored:
    done = False

    def step(self, data: bytes) -> bytes:
        return data

    def more(self) -> bytes:
        return b""


class _Deflate:
    def __init__(self) -> None:
        self._d = zlib.decompressobj(-15)

    def step(self, data: bytes) -> bytes:
        return self._d.decompress(data, OUT_BYTES)

    def more(self) -> bytes:  # output held back by the OUT_BYTES cap
        return self._d.decompress(self._d.unconsumed_tail, OUT_BYTES)

    @property
    def done(self) -> bool:
        return bool(self._d.eof)


class _Bounded:
    """bzip2 and LZMA: their decompressors take ``max_length`` and keep what is left."""

    def __init__(self, make: Any) -> None:
        self._make = make
        self._d: Any = None
        self._head = b""

    def step(self, data: bytes) -> bytes:
        if self._d is None:
            self._head += data
            self._d, data = self._make(self._head)
            if self._d is None:
                return b""
        return bytes(self._d.decompress(data, OUT_BYTES))

    def more(self) -> bytes:
        if self._d is None or self._d.needs_input or self._d.eof:
            return b""
        return bytes(self._d.decompress(b"", OUT_BYTES))

    @property
    def done(self) -> bool:
        return self._d is not None and bool(self._d.eof)


def _bz2(head: bytes) -> tuple[Any, bytes]:
    return bz2.BZ2Decompressor(), head


def _lzma(head: bytes) -> tuple[Any, bytes]:
    """The zip LZMA header (version, properties' size, properties), then raw LZMA1."""
    if len(head) < 4:
        return None, b""
    (psize,) = struct.unpack("<H", head[2:4])
    if len(head) < 4 + psize:
        return None, b""
    props = head[4:4 + psize]
    dec = lzma.LZMADecompressor(lzma.FORMAT_RAW, filters=[
        lzma._decode_filter_properties(lzma.FILTER_LZMA1, props)])  # type: ignore[attr-defined]
    return dec, head[4 + psize:]


def _inflater(method: int) -> _Inflater:
    if method == zipfile.ZIP_STORED:
        return _Stored()
    if method == zipfile.ZIP_DEFLATED:
        return _Deflate()
    if method == zipfile.ZIP_BZIP2:
        return _Bounded(_bz2)
    if method == zipfile.ZIP_LZMA:
        return _Bounded(_lzma)
    raise NotImplementedError(f"compression method {method}")


class InflateBudget:
    """Inflated bytes a whole bundle may produce, shared by every member read from it."""

    def __init__(self, limit_bytes: int) -> None:
        self.limit_bytes = limit_bytes
        self.used_bytes = 0

    def take(self, n: int, name: str) -> None:
        self.used_bytes += n
        if self.used_bytes > self.limit_bytes:
            raise BundleError(Problem(
                "zip.too_large", f"the entries inflate past the limit of {self.limit_bytes} "
                "bytes for one bundle", file=name,
                hint="split the recording into shorter sessions (HDMAP_MAX_INFLATED_BYTES)"))


def _bad(name: str, why: str) -> BundleError:
    return BundleError(Problem("zip.bad_member", f"the archive member cannot be read ({why})",
                               file=name, hint="upload the bundle again; the archive is "
                               "damaged or was made to mislead"))


def _raw_info(info: zipfile.ZipInfo) -> zipfile.ZipInfo:
    """``info`` read as stored: ``zipfile`` finds the local header and hands over the
    compressed bytes, nothing more (no CRC: ours is taken of the inflated bytes)."""
    raw = copy.copy(info)
    raw.compress_type = zipfile.ZIP_STORED
    raw.file_size = info.compress_size
    raw.CRC = None  # type: ignore[assignment]
    return raw


def iter_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, budget: InflateBudget | None,
                name: str | None = None) -> Iterator[bytes]:
    """The inflated bytes of ``info`` in pieces of at most 1 MiB; raises ``zip.bad_member``
    as soon as they run past the declared size (or at the end: short, bad CRC, a stream cut
    off) and ``zip.too_large`` when the ``budget`` is spent."""
    shown = name or info.filename
    declared = info.file_size
    inflater = _inflater(info.compress_type)
    crc = 0
    total = 0
    with zf.open(_raw_info(info)) as src:
        while True:
            data = src.read(READ_BYTES)
            out = inflater.step(data) if data else inflater.more()
            while out:
                total += len(out)
                if total > declared:
                    raise _bad(shown, f"it inflates past its declared {declared} bytes")
                if budget is not None:
                    budget.take(len(out), shown)
                crc = zlib.crc32(out, crc)
                yield out
                if len(out) < OUT_BYTES and not isinstance(inflater, _Bounded):
                    break
                out = inflater.more()
            if not data:
                break
    if info.compress_type != zipfile.ZIP_STORED and not inflater.done:
        raise _bad(shown, "its compressed data ends early")
    if total != declared:
        raise _bad(shown, f"{total} bytes where {declared} are declared")
    if crc != info.CRC:
        raise _bad(shown, "bad CRC-32")


def read_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, budget: InflateBudget | None,
                name: str | None = None) -> bytes:
    """The whole member (its declared size, at most) in memory."""
    return b"".join(iter_member(zf, info, budget, name))


def inflation_problems(infos: list[zipfile.ZipInfo], archive_bytes: int, max_ratio: float,
                       max_inflated_bytes: int, where: str | None = None) -> list[Problem]:
    """Zip bombs judged from the declared sizes: an entry over ``RATIO_MIN_BYTES`` or the
    whole archive expanding more than ``max_ratio``, or more than ``max_inflated_bytes`` in
    all (a member that lies about its size is caught when it is read)."""
    problems: list[Problem] = []
    total = 0
    for i in infos:
        total += i.file_size
        if i.file_size > RATIO_MIN_BYTES and i.file_size > max_ratio * max(i.compress_size, 1):
            problems.append(Problem(
                "zip.bomb_ratio", f"entry {quoted(i.filename)} expands "
                f"{i.file_size / max(i.compress_size, 1):.0f}x, over the limit of "
                f"{max_ratio:.0f}x", file=where or i.filename,
                hint="this does not look like a recording; re-export the bundle"))
    if total > ARCHIVE_RATIO_MIN_BYTES and total > max_ratio * max(archive_bytes, 1):
        problems.append(Problem(
            "zip.bomb_ratio", f"the archive's {len(infos)} entries expand "
            f"{total / max(archive_bytes, 1):.0f}x in all, over the limit of "
            f"{max_ratio:.0f}x", file=where,
            hint="this does not look like a recording; re-export the bundle"))
    if total > max_inflated_bytes:
        problems.append(Problem(
            "zip.too_large", f"entries expand to {total} bytes, over the limit of "
            f"{max_inflated_bytes} (HDMAP_MAX_INFLATED_BYTES)", file=where,
            hint="split the recording into shorter sessions"))
    return problems
