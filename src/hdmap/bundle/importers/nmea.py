"""NMEA 0183 RMC and GGA sentences (a ``.nmea`` log, or the lines a BlackVue camera keeps in
its ``gps `` box) -> fixes with UTC times.

A sentence is ``$<talker><type>,<fields>*<hh>``: ``hh`` is the XOR of every character between
``$`` and ``*`` in hexadecimal. A line whose checksum is missing or wrong, or whose fields do
not parse, is skipped and counted (:class:`NmeaLog`); the importers say how many. Read:

- ``RMC``: time ``hhmmss.ss``, status ``A`` (valid) / ``V``, latitude ``ddmm.mmmm`` + N/S,
  longitude ``dddmm.mmmm`` + E/W, speed over ground (knots), course (degrees true), date
  ``ddmmyy``;
- ``GGA``: time, latitude, longitude, fix quality (0 = no fix), satellites, HDOP, altitude above
  mean sea level (metres) and the geoid separation (metres; ellipsoidal height = altitude +
  separation).

Sentences of one epoch (the same time of day, one after the other) make one fix: the position
from RMC where there is one (as exiftool and mapillary_tools take it), the height and HDOP from
GGA. GGA has no date: it takes the date of the epoch's RMC, else of the last RMC before it
(rolling over midnight), else of the first RMC or a reference time (:func:`fixes`). Any talker
(``GP``, ``GN``, ``GL``, ...) is read. A line may start with a ``[milliseconds]`` camera time
(BlackVue), kept as :attr:`Sentence.camera_ms` (one at or past 2100 makes the line
unreadable).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from datetime import UTC, datetime

import numpy as np

from hdmap.bundle.model import F64, I64
from hdmap.bundle.validate import PLAUSIBLE_T_NS

KNOT_MPS = 1852.0 / 3600.0
DAY_MS = 86_400_000
LINE = re.compile(r"^\s*(?:\[(\d+)\])?\s*(\$[^*\s]*)(?:\*([0-9A-Fa-f]{2}))?", re.ASCII)
TIME_OF_DAY = re.compile(r"^(\d\d)(\d\d)(\d\d)(\.\d+)?$", re.ASCII)
DEGREES_MINUTES = re.compile(r"^(\d+)(\d\d\.\d+|\d\d)$", re.ASCII)
#: a camera time (Unix ms) at or past 2100-01-01 is not a clock: its line is unreadable
CAMERA_MS_END = PLAUSIBLE_T_NS[1] // 10**6


def checksum(body: str) -> int:
    """XOR of the characters of ``body`` (the text between ``$`` and ``*``)."""
    out = 0
    for ch in body.encode("ascii", "replace"):
        out ^= ch
    return out


@dataclass(frozen=True, slots=True)
class Sentence:
    """One RMC or GGA sentence; NaN / None where the field is empty."""

    kind: str  # "RMC" or "GGA"
    tod_ms: int  # UTC time of day
    lat_deg: float
    lon_deg: float
    valid: bool  # RMC status A, GGA quality >= 1
    date_ordinal: int | None = None  # RMC: proleptic Gregorian ordinal of the UTC date
    speed_mps: float = float("nan")
    course_deg: float = float("nan")
    alt_msl_m: float = float("nan")
    geoid_sep_m: float = float("nan")
    hdop: float = float("nan")
    camera_ms: int | None = None
    line: int = 0


@dataclass(slots=True)
class NmeaLog:
    sentences: list[Sentence] = field(default_factory=list)
    bad_checksum: int = 0  # lines with a missing or wrong checksum
    unreadable: int = 0  # lines with a good checksum whose RMC / GGA fields do not parse
    first_bad_line: int | None = None

    def skipped(self) -> int:
        return self.bad_checksum + self.unreadable

    def skipped_detail(self) -> str:
        lines = "line" if self.bad_checksum == 1 else "lines"
        return (f"{self.bad_checksum} {lines} with a missing or wrong checksum, "
                f"{self.unreadable} with unreadable fields (first at line {self.first_bad_line})")


def _degrees(value: str, hemisphere: str, negative: str) -> float:
    m = DEGREES_MINUTES.match(value)
    if m is None:
        raise ValueError(f"not ddmm.mmmm: {value!r}")
    deg = float(m.group(1)) + float(m.group(2)) / 60.0
    if hemisphere not in ("N", "S", "E", "W"):
        raise ValueError(f"hemisphere {hemisphere!r}")
    return -deg if hemisphere == negative else deg


def _time_of_day_ms(value: str) -> int:
    m = TIME_OF_DAY.match(value)
    if m is None:
        raise ValueError(f"not hhmmss.ss: {value!r}")
    h, mi, s = int(m.group(1)), int(m.group(2)), int(m.group(3))
    if h > 23 or mi > 59 or s > 60:
        raise ValueError(f"time {value!r}")
    frac = round(float(m.group(4)) * 1000) if m.group(4) else 0
    return ((h * 60 + mi) * 60 + s) * 1000 + frac


def _float(value: str) -> float:
    return float(value) if value else float("nan")


def _date_ordinal(value: str) -> int:
    if len(value) != 6 or not value.isdigit():
        raise ValueError(f"not ddmmyy: {value!r}")
    # pynmea2 / strptime('%y'): 69..99 -> 19xx, 00..68 -> 20xx
    return datetime.strptime(value, "%d%m%y").toordinal()


def _camera_ms(digits: str | None) -> int | None:
    """A line's ``[milliseconds]``; ValueError at or past 2100 (checked on the digits first:
    Python refuses ``int()`` of more than 4300)."""
    if not digits:
        return None
    if len(digits) > len(str(CAMERA_MS_END)) or int(digits) >= CAMERA_MS_END:
        raise ValueError(f"camera time {digits[:20]} ms is past 2100")
    return int(digits)


def parse_fields(kind: str, f: list[str], camera_ms: int | None, line: int) -> Sentence | None:
    """The sentence of ``kind`` from its comma-separated fields (after the address); None for
    a sentence without a position (no fix yet); ValueError for fields that do not parse."""
    if kind == "RMC":
        if len(f) < 9:
            raise ValueError(f"RMC has {len(f)} fields, needs 9")
        if not f[2] or not f[4]:
            return None
        speed_kn = _float(f[6])
        return Sentence("RMC", _time_of_day_ms(f[0]), _degrees(f[2], f[3], "S"),
                        _degrees(f[4], f[5], "W"), f[1] == "A",
                        date_ordinal=_date_ordinal(f[8]), speed_mps=speed_kn * KNOT_MPS,
                        course_deg=_float(f[7]), camera_ms=camera_ms, line=line)
    if len(f) < 11:
        raise ValueError(f"GGA has {len(f)} fields, needs 11")
    if not f[1] or not f[3]:
        return None
    quality = int(f[5]) if f[5] else 0
    return Sentence("GGA", _time_of_day_ms(f[0]), _degrees(f[1], f[2], "S"),
                    _degrees(f[3], f[4], "W"), quality >= 1, alt_msl_m=_float(f[8]),
                    geoid_sep_m=_float(f[10]), hdop=_float(f[7]), camera_ms=camera_ms,
                    line=line)


def parse_lines(lines: list[str]) -> NmeaLog:
    """Every RMC and GGA sentence of ``lines`` (other sentence types are ignored)."""
    log = NmeaLog()

    def bad(n: int, what: str) -> None:
        setattr(log, what, getattr(log, what) + 1)
        if log.first_bad_line is None:
            log.first_bad_line = n

    for n, text in enumerate(lines, start=1):
        m = LINE.match(text)
        if m is None or len(m.group(2)) < 7:
            continue
        body = m.group(2)[1:]
        kind = body[2:5]
        if kind not in ("RMC", "GGA"):
            continue
        if m.group(3) is None or int(m.group(3), 16) != checksum(body):
            bad(n, "bad_checksum")
            continue
        try:
            s = parse_fields(kind, body.split(",")[1:], _camera_ms(m.group(1)), n)
        except ValueError:
            bad(n, "unreadable")
            continue
        if s is not None:
            log.sentences.append(s)
    return log


@dataclass(slots=True)
class NmeaFixes:
    """One fix per epoch with a valid position; ``utc_ns`` -1 where no date is known."""

    utc_ns: I64
    camera_ms: I64  # -1 where the line carries none
    lat_deg: F64
    lon_deg: F64
    height_m: F64  # ellipsoidal (GGA altitude + separation) or above MSL, NaN if none
    height_above_msl: np.ndarray  # bool: GGA without a geoid separation
    speed_mps: F64
    hdop: F64
    with_rmc: np.ndarray  # bool: the epoch had an RMC sentence (its own date)
    kinds: str  # "RMC+GGA", "RMC", "GGA"

    def __len__(self) -> int:
        return int(self.utc_ns.shape[0])

    def subset(self, index: np.ndarray) -> NmeaFixes:
        """The fixes at ``index`` (indices or a boolean mask)."""
        return NmeaFixes(
            utc_ns=self.utc_ns[index], camera_ms=self.camera_ms[index],
            lat_deg=self.lat_deg[index], lon_deg=self.lon_deg[index],
            height_m=self.height_m[index], height_above_msl=self.height_above_msl[index],
            speed_mps=self.speed_mps[index], hdop=self.hdop[index],
            with_rmc=self.with_rmc[index], kinds=self.kinds)


def epochs(sentences: list[Sentence]) -> list[list[Sentence]]:
    """Runs of consecutive sentences with the same time of day (and camera time, if any)."""
    out: list[list[Sentence]] = []
    for s in sentences:
        if out and out[-1][0].tod_ms == s.tod_ms:
            out[-1].append(s)
        else:
            out.append([s])
    return out


def fixes(log: NmeaLog, reference_ms: int | None = None) -> NmeaFixes:
    """The valid epochs of ``log`` as fixes. An epoch without an RMC takes the date of the
    last RMC before it (the next day if its time of day is earlier), else the date that puts
    it closest to ``reference_ms`` (Unix ms, e.g. the camera clock), else no UTC (-1)."""
    rows: list[tuple[int, int, float, float, float, bool, float, float, bool]] = []
    last_date: tuple[int, int] | None = None  # (ordinal, tod_ms) of the last RMC
    epoch0 = datetime(1970, 1, 1, tzinfo=UTC).toordinal()
    kinds: set[str] = set()
    first_rmc = next((s for s in log.sentences if s.kind == "RMC" and s.date_ordinal), None)
    if reference_ms is None and first_rmc is not None and first_rmc.date_ordinal is not None:
        reference_ms = (first_rmc.date_ordinal - epoch0) * DAY_MS + first_rmc.tod_ms
    for group in epochs(log.sentences):
        rmc = next((s for s in group if s.kind == "RMC"), None)
        gga = next((s for s in group if s.kind == "GGA"), None)
        if rmc is not None and rmc.date_ordinal is not None:
            last_date = (rmc.date_ordinal, rmc.tod_ms)
        main = rmc if rmc is not None else gga
        assert main is not None
        if not ((rmc is None or rmc.valid) and (gga is None or gga.valid)):
            continue
        kinds.update(s.kind for s in group)
        cam = next((s.camera_ms for s in group if s.camera_ms is not None), None)
        ref = cam if cam is not None else reference_ms
        if last_date is not None:
            ordinal = last_date[0] + (1 if main.tod_ms < last_date[1] else 0)
            utc_ms = (ordinal - epoch0) * DAY_MS + main.tod_ms
        elif ref is not None:
            utc_ms = nearest_time_of_day(main.tod_ms, ref)
        else:
            utc_ms = -1
        height, msl = float("nan"), False
        if gga is not None and np.isfinite(gga.alt_msl_m):
            msl = not np.isfinite(gga.geoid_sep_m)
            height = gga.alt_msl_m + (0.0 if msl else gga.geoid_sep_m)
        rows.append((utc_ms * 10**6 if utc_ms >= 0 else -1, -1 if cam is None else cam,
                     main.lat_deg, main.lon_deg, height, msl,
                     rmc.speed_mps if rmc is not None else float("nan"),
                     gga.hdop if gga is not None else float("nan"), rmc is not None))
    cols: list[tuple[object, ...]] = list(zip(*rows, strict=True)) if rows else [()] * 9
    return NmeaFixes(
        utc_ns=np.array(cols[0], np.int64), camera_ms=np.array(cols[1], np.int64),
        lat_deg=np.array(cols[2], np.float64), lon_deg=np.array(cols[3], np.float64),
        height_m=np.array(cols[4], np.float64), height_above_msl=np.array(cols[5], bool),
        speed_mps=np.array(cols[6], np.float64), hdop=np.array(cols[7], np.float64),
        with_rmc=np.array(cols[8], bool), kinds="+".join(sorted(kinds, reverse=True)))


def nearest_time_of_day(tod_ms: int, reference_ms: int) -> int:
    """The Unix ms whose UTC time of day is ``tod_ms``, closest to ``reference_ms``."""
    delta = (tod_ms - reference_ms % DAY_MS + DAY_MS // 2) % DAY_MS - DAY_MS // 2
    return reference_ms + delta
