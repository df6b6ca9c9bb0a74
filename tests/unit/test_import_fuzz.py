"""Fuzz the track importers: mutated GPX, NMEA and BlackVue ``free/gps `` inputs through the
public readers (``read_track_file``, ``nmea.parse_lines`` / ``fixes``, ``import_video_track``,
``import_blackvue``) must either read or refuse with an :class:`HdmapError` (``import.*``),
never a bare ``OverflowError``, ``ValueError``, ``IndexError``, ``struct.error``, ...

Seeded (``derandomize``): the same examples every run; a failure prints the shrunk input.
Regression tests for what it found are in ``test_import_video_track.py`` and
``test_import_blackvue.py``.
"""

from __future__ import annotations

import os
import re
import struct
import tempfile
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import pytest

from hdmap.bundle.importers.blackvue import import_blackvue
from hdmap.bundle.importers.mp4 import Movie, open_movie
from hdmap.bundle.importers.nmea import fixes as nmea_fixes
from hdmap.bundle.importers.nmea import parse_lines
from hdmap.bundle.importers.sidetrack import read_track_file
from hdmap.bundle.importers.video_track import import_video_track
from hdmap.errors import HdmapError
from tests.mp4_build import (
    blackvue_free,
    box,
    drive_north,
    gga,
    gpx,
    insert_top_box,
    nmea,
    rmc,
    with_creation,
    write_video,
)

hypothesis = pytest.importorskip("hypothesis")
st = pytest.importorskip("hypothesis.strategies")
given, settings, HealthCheck = hypothesis.given, hypothesis.settings, hypothesis.HealthCheck

T0 = datetime(2026, 5, 28, 9, 30, 0, tzinfo=UTC)
#: HDMAP_FUZZ_EXAMPLES=5000 for a longer hunt (the default keeps the test at a few seconds)
FUZZ = settings(max_examples=int(os.environ.get("HDMAP_FUZZ_EXAMPLES", "150")), deadline=None,
                derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
#: values that broke (or might break) a reader: dates out of range, numbers past float / int64
#: or past int()'s 4300 digits,
#: empty fields, non-ASCII digits, NUL
NASTY = ["", "0", "-0", "-1", "nan", "inf", "-inf", "1e400", "1e-400", "9" * 25, "0" * 20,
         "0001-01-01T00:00:00Z", "9999-12-31T23:59:59Z", "1970-01-01T00:00:00Z",
         "1969-12-31T23:59:59.999Z", "2026-05-28T09:30:00+99:99", "2026-02-30T00:00:00Z",
         "2026-05-28T24:00:00Z", "2026-05-28T09:30:00.9999999999Z", "\u0663\u0663", "\x00",
         "\u00e9", ".", "235960.9999", "999999", "000000", "320299", "010100", "A", "V", "N",
         "S", "E", "W", "99999.9999", "-4807.038", "18000.0", "9999999999999999",
         "18446744073709551616", "9" * 5000, "<", "&amp;", "]]>"]
TOKEN = re.compile(r"[^,<>\"\s*\[\]=/]+")


@dataclass(frozen=True, slots=True)
class Base:
    """The unmutated inputs: a 3 s video (creation time T0), its GPX and BlackVue lines."""

    plain: Path  # the video without a creation time
    movie: Movie
    gpx: str
    lines: list[str]  # [camera ms]$GPRMC / $GPGGA, the camera clock on UTC+2


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> Base:
    d = tmp_path_factory.mktemp("fuzz")
    plain = write_video(d / "plain.mp4", 90, 30.0)
    movie = open_movie(with_creation(plain, d / "clip.mp4", int(T0.timestamp())))
    points = drive_north(T0, 3)
    lines = [f"[{int(t.timestamp() * 1000) + 7_200_000}]{s}" for t, la, lo in points
             for s in (rmc(t, la, lo), gga(t, la, lo))]
    return Base(plain=plain, movie=movie, gpx=gpx(points), lines=lines)


def mutate(text: str, data: st.DataObject) -> str:
    """``text`` with 1..4 of its tokens (numbers, names, dates) replaced by nasty values or
    random text, or characters inserted / deleted."""
    for _ in range(data.draw(st.integers(1, 4))):
        spans = [m.span() for m in TOKEN.finditer(text)]
        how = data.draw(st.sampled_from(["nasty", "random", "insert", "delete"]))
        if how in ("nasty", "random") and spans:
            a, b = data.draw(st.sampled_from(spans))
            new = (data.draw(st.sampled_from(NASTY)) if how == "nasty"
                   else data.draw(st.text(max_size=12)))
            text = text[:a] + new + text[b:]
        elif how == "insert":
            at = data.draw(st.integers(0, len(text)))
            text = text[:at] + data.draw(st.text(min_size=1, max_size=6)) + text[at:]
        elif text:
            at = data.draw(st.integers(0, len(text) - 1))
            text = text[:at] + text[at + data.draw(st.integers(1, 8)):]
    return text


def nmea_mutated(lines: list[str], data: st.DataObject) -> list[str]:
    """``lines`` with the fields of some mutated and their checksums made right again (so
    the fields reach the parser), or left wrong."""
    out = []
    for line in lines:
        if not data.draw(st.booleans()):
            out.append(line)
            continue
        cam, rest = line[1:].split("]", 1)
        body = rest[1:rest.index("*")]
        cam = data.draw(st.one_of(st.just(cam), st.sampled_from(NASTY)))
        if data.draw(st.booleans()):  # else only the camera time
            body = mutate(body, data)
        fixed = nmea(body) if data.draw(st.booleans()) else f"${body}*00"
        out.append(f"[{cam}]{fixed}" if data.draw(st.booleans()) else fixed)
    return out


def refused_with_a_code(err: HdmapError) -> None:
    assert err.code.startswith("import."), err.code


OFFSETS = st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True),
                    st.sampled_from([1e20, -1e20, 3.2e9, -7200.0, 0.0]))


@FUZZ
@given(data=st.data(), offset_s=OFFSETS)
def test_mutated_gpx_is_read_or_refused(base: Base, data: st.DataObject,
                                        offset_s: float | None) -> None:
    text = mutate(base.gpx, data)
    with tempfile.TemporaryDirectory() as tmp:
        track = Path(tmp) / "clip.gpx"
        track.write_text(text, encoding="utf-8", errors="surrogateescape")
        try:
            import_video_track(base.movie, track, offset_s, 90.0)
        except HdmapError as err:
            refused_with_a_code(err)


@FUZZ
@given(data=st.data(), offset_s=OFFSETS, reference_ms=st.one_of(
    st.none(), st.integers(-(2**63), 2**63 - 1), st.integers(0, 4_102_444_800_000)))
def test_mutated_nmea_is_read_or_refused(base: Base, data: st.DataObject,
                                         offset_s: float | None,
                                         reference_ms: int | None) -> None:
    lines = nmea_mutated(base.lines, data)
    log = parse_lines(lines)  # never raises: bad lines are counted
    assert log.bad_checksum + log.unreadable + len(log.sentences) <= len(lines)
    if reference_ms is None or 0 <= reference_ms < 4_102_444_800_000:
        nmea_fixes(log, reference_ms)  # reference_ms as the importers pass it
    with tempfile.TemporaryDirectory() as tmp:
        track = Path(tmp) / "clip.nmea"
        track.write_text("\n".join(lines), encoding="utf-8", errors="surrogateescape")
        try:
            read_track_file(track, None)
            import_video_track(base.movie, track, offset_s, 90.0)
        except HdmapError as err:
            refused_with_a_code(err)


@FUZZ
@given(data=st.data())
def test_mutated_blackvue_log_is_read_or_refused(base: Base,
                                                 data: st.DataObject) -> None:
    lines = nmea_mutated(base.lines, data)
    free = bytearray(blackvue_free(lines, model=data.draw(st.sampled_from(
        ["DR900X Plus", "", '"}', "\u00e9" * 3]))))
    cprt = data.draw(st.sampled_from([None, b"[" * 100_000, b'{"model": null}', b"\xff" * 5,
                                      b"Pittasoft Co., Ltd.;DR900S-1CH;1.0", b";"]))
    if cprt is not None:  # the model box as another writer (or a corrupt file) has it
        at = free.index(b"cprt") - 4
        free = bytearray(free[:at] + box("cprt", cprt))
        free[:4] = struct.pack(">I", len(free))
    for _ in range(data.draw(st.integers(0, 3))):  # bytes of the inner boxes (sizes, types)
        at = data.draw(st.integers(8, len(free) - 1))
        free[at] = data.draw(st.integers(0, 255))
    with tempfile.TemporaryDirectory() as tmp:
        mp4 = insert_top_box(base.plain, Path(tmp) / "bv.mp4", bytes(free))
        try:
            import_blackvue(open_movie(mp4), 120.0)
        except HdmapError as err:
            refused_with_a_code(err)
