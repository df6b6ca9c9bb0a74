"""Zip members are inflated as a stream, never past their declared size nor the bundle's
budget: a member that lies about its size costs a few MiB of memory whatever it holds
(``zipfile.read`` would hold all of it), for each compression method we read."""

from __future__ import annotations

import bz2
import lzma
import struct
import tracemalloc
import zipfile
import zlib

import pytest

from hdmap.bundle.zipread import InflateBudget, inflation_problems, read_member
from hdmap.errors import BundleError
from tests.reliability.corpus import RawEntry, raw_zip, zeros_deflated

ZEROS_MIB = 256


def _lzma_member(data: bytes) -> bytes:
    filters = [{"id": lzma.FILTER_LZMA1, "preset": 1}]
    props = lzma._encode_filter_properties(filters[0])  # type: ignore[attr-defined]
    body = lzma.compress(data, format=lzma.FORMAT_RAW, filters=filters)
    return struct.pack("<BBH", 9, 4, len(props)) + props + body


def _bomb(method: str) -> bytes:
    zeros = bytes(ZEROS_MIB << 20) if method != "deflate" else b""
    return {"deflate": lambda: zeros_deflated(ZEROS_MIB),
            "bzip2": lambda: bz2.compress(zeros),
            "lzma": lambda: _lzma_member(zeros)}[method]()


METHODS = {"deflate": 8, "bzip2": 12, "lzma": 14}


def _zip(tmp_path: object, payload: bytes, method: int, size: int, crc: int) -> zipfile.ZipFile:
    from pathlib import Path

    assert isinstance(tmp_path, Path)
    path = raw_zip(tmp_path / "z.zip", [RawEntry(b"manifest.json", payload, size, crc,
                                                 method)])
    return zipfile.ZipFile(path)


@pytest.mark.parametrize("method", sorted(METHODS))
def test_a_member_declaring_600_bytes_stops_at_600(method: str, tmp_path: object) -> None:
    payload = _bomb(method)
    zf = _zip(tmp_path, payload, METHODS[method], 600, 0)
    tracemalloc.start()
    try:
        with pytest.raises(BundleError) as exc:
            read_member(zf, zf.infolist()[0], None)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert exc.value.code == "zip.bad_member"
    assert "past its declared 600 bytes" in exc.value.problems[0].message
    assert peak < 8 << 20, f"{peak} bytes held while refusing a {ZEROS_MIB} MiB member"


@pytest.mark.parametrize("method", sorted(METHODS))
def test_honest_members_read_whole(method: str, tmp_path: object) -> None:
    data = b"t_ns,lat_deg\n" + b"".join(b"%d,51.0\n" % i for i in range(300_000))
    payload = {"deflate": lambda: zlib.compress(data, 6)[2:-4], "bzip2": lambda: bz2.compress(
        data), "lzma": lambda: _lzma_member(data)}[method]()
    zf = _zip(tmp_path, payload, METHODS[method], len(data), zlib.crc32(data))
    assert read_member(zf, zf.infolist()[0], InflateBudget(len(data))) == data
    zf = _zip(tmp_path, payload, METHODS[method], len(data), zlib.crc32(data) ^ 1)
    with pytest.raises(BundleError, match="bad CRC"):
        read_member(zf, zf.infolist()[0], None)
    zf = _zip(tmp_path, payload, METHODS[method], len(data) + 1, zlib.crc32(data))
    with pytest.raises(BundleError, match="where"):
        read_member(zf, zf.infolist()[0], None)


def test_the_budget_is_shared_by_the_members(tmp_path: object) -> None:
    data = bytes(range(256)) * 4096  # 1 MiB
    payload = zlib.compress(data)[2:-4]
    zf = _zip(tmp_path, payload, 8, len(data), zlib.crc32(data))
    budget = InflateBudget(int(2.5 * len(data)))
    read_member(zf, zf.infolist()[0], budget)
    read_member(zf, zf.infolist()[0], budget)
    with pytest.raises(BundleError) as exc:
        read_member(zf, zf.infolist()[0], budget)
    assert exc.value.code == "zip.too_large"


def test_many_small_bombs_are_a_bomb_together() -> None:
    one = zeros_deflated(1)
    infos = []
    for i in range(1024):
        info = zipfile.ZipInfo(f"z{i}")
        info.file_size, info.compress_size = 1 << 20, len(one)
        infos.append(info)
    codes = [p.code for p in inflation_problems(infos, 1024 * (len(one) + 100), 200.0,
                                                 16 << 30)]
    assert codes.count("zip.bomb_ratio") == 1025  # each entry, and the archive
    assert [p.code for p in inflation_problems(infos, 1024 * (len(one) + 100), 200.0,
                                               (1 << 30) - 1)][-1] == "zip.too_large"
    honest = zipfile.ZipInfo("frames/000000.png")
    honest.file_size, honest.compress_size = 900_000, 880_000
    assert inflation_problems([honest], 900_000, 200.0, 16 << 30) == []
