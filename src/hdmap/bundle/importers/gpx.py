"""GPX 1.0 / 1.1 track points -> fixes with UTC times (the standard library's XML parser).

Read: every ``trkpt`` (in document order, all tracks and segments), its ``lat`` and ``lon``
attributes, ``time`` (``xsd:dateTime``; GPX says UTC, so a time without a zone is UTC, one
with an offset is converted), ``ele`` (metres; GPX does not name the datum: devices write
above mean sea level), ``hdop``, ``fix`` (``none`` drops the point) and a speed where one is
written (GPX 1.0's ``speed``, or an extension element named ``speed``, m/s). Names are matched
by their local part, so any namespace (GPX 1.0, 1.1, Garmin's TrackPointExtension) reads.
Points without a usable time (none, unreadable, or outside 2000..2100 UTC, the range
:data:`hdmap.bundle.validate.PLAUSIBLE_T_NS` accepts: ``0001-01-01`` is a logger's "no time")
are counted and skipped, and so are points whose ``lat`` / ``lon`` parse but are no coordinate
(``nan``, ``inf``, beyond +-90 / +-180 degrees: a logger without a fix writes ``lat="nan"``).
The parser resolves no external entities
(``xml.etree`` never does) and refuses a document type declaration, so that an entity
expansion cannot blow up.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from hdmap.bundle.model import F64, I64
from hdmap.bundle.validate import PLAUSIBLE_T_NS

DATETIME = re.compile(r"^(\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d)(\.\d+)?(Z|[+-]\d\d:?\d\d)?$",
                      re.ASCII)


class GpxError(ValueError):
    """The file is not a GPX document hdmap reads (the message says why)."""


@dataclass(slots=True)
class GpxPoints:
    utc_ns: I64
    lat_deg: F64
    lon_deg: F64
    ele_m: F64  # NaN where not given
    hdop: F64
    speed_mps: F64
    without_time: int  # points skipped: no usable time (none, unreadable, outside 2000..2100)
    no_fix: int  # points skipped: <fix>none</fix>
    bad_position: int = 0  # points skipped: lat / lon NaN, infinite or out of range

    def __len__(self) -> int:
        return int(self.utc_ns.shape[0])


def parse_time_ns(text: str) -> int:
    """``xsd:dateTime`` -> Unix ns (UTC); a time without a zone is UTC (GPX's rule)."""
    m = DATETIME.match(text.strip())
    if m is None:
        raise ValueError(f"not an ISO 8601 date and time: {text.strip()[:40]!r}")
    base = datetime.fromisoformat(m.group(1))
    zone = m.group(3) or "Z"
    offset_s = 0
    if zone != "Z":
        sign = -1 if zone[0] == "-" else 1
        digits = zone[1:].replace(":", "")
        offset_s = sign * (int(digits[:2]) * 3600 + int(digits[2:]) * 60)
    whole = int(base.replace(tzinfo=UTC).timestamp()) - offset_s
    frac = m.group(2) or ".0"
    frac_ns = int((frac[1:] + "000000000")[:9])
    return whole * 10**9 + frac_ns


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def _child_text(el: ET.Element, name: str) -> str | None:
    for c in el:
        if _local(c.tag) == name:
            return (c.text or "").strip()
    return None


def _speed(el: ET.Element) -> float:
    direct = _child_text(el, "speed")
    if direct:
        return float(direct)
    for c in el.iter():
        if _local(c.tag) == "speed" and (c.text or "").strip():
            return float((c.text or "").strip())
    return float("nan")


def _number(text: str | None) -> float:
    return float(text) if text else float("nan")


def read_gpx(path: Path) -> GpxPoints:
    """The track points of ``path``; :class:`GpxError` if it is not GPX or a point's
    coordinates do not parse, OSError if it cannot be read."""
    data = path.read_bytes()
    if b"<!DOCTYPE" in data[:4096] or b"<!ENTITY" in data:
        raise GpxError("the file declares a document type or entities (GPX has none)")
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise GpxError(f"not well-formed XML ({exc})") from exc
    except LookupError as exc:  # <?xml encoding="..."?> names a codec Python lacks
        raise GpxError(f"the XML declaration names an unknown encoding ({exc}); GPX is "
                       "UTF-8") from exc
    if _local(root.tag) != "gpx":
        raise GpxError(f"the root element is <{_local(root.tag)}>, not <gpx>")
    rows: list[tuple[int, float, float, float, float, float]] = []
    without_time = no_fix = bad_position = 0
    for pt in root.iter():
        if _local(pt.tag) != "trkpt":
            continue
        try:
            lat, lon = float(pt.attrib["lat"]), float(pt.attrib["lon"])
        except (KeyError, ValueError) as exc:
            raise GpxError(f"track point {len(rows) + without_time + no_fix + bad_position + 1} "
                           f"has no readable lat / lon ({exc})") from exc
        if not (abs(lat) <= 90.0 and abs(lon) <= 180.0):  # False for NaN too
            bad_position += 1
            continue
        if _child_text(pt, "fix") == "none":
            no_fix += 1
            continue
        stamp = _child_text(pt, "time")
        try:
            t_ns = parse_time_ns(stamp) if stamp else None
        except ValueError:
            t_ns = None
        if t_ns is None or not PLAUSIBLE_T_NS[0] <= t_ns < PLAUSIBLE_T_NS[1]:
            without_time += 1
            continue
        try:
            rows.append((t_ns, lat, lon, _number(_child_text(pt, "ele")),
                         _number(_child_text(pt, "hdop")), _speed(pt)))
        except ValueError as exc:
            raise GpxError(f"track point {len(rows) + without_time + no_fix + bad_position + 1}"
                           f": a number does not parse ({exc})") from exc
    cols: list[tuple[object, ...]] = list(zip(*rows, strict=True)) if rows else [()] * 6
    return GpxPoints(utc_ns=np.array(cols[0], np.int64), lat_deg=np.array(cols[1], np.float64),
                     lon_deg=np.array(cols[2], np.float64), ele_m=np.array(cols[3], np.float64),
                     hdop=np.array(cols[4], np.float64), speed_mps=np.array(cols[5], np.float64),
                     without_time=without_time, no_fix=no_fix, bad_position=bad_position)
