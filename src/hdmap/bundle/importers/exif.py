"""One photo's EXIF as bundle values, read with ``exifread``.

Positions: ``GPSLatitude``/``GPSLongitude`` with their ``Ref`` (degrees, minutes, seconds as
rationals), ``GPSAltitude`` with ``GPSAltitudeRef`` (1 = below sea level; metres above mean
sea level), ``GPSHPositioningError`` (metres), else the Mapillary app's
``MAPGPSAccuracyMeters`` in ``ImageDescription`` (the phone's horizontal accuracy, metres),
and ``GPSDOP``. Times, best first:
``DateTimeOriginal`` + ``SubSecTimeOriginal`` + ``OffsetTimeOriginal`` (EXIF 2.31), the same
without an offset (the offset then comes from ``GPSDateStamp``/``GPSTimeStamp``, rounded to
15 minutes), the GPS time alone, and the Mapillary app's ``MAPCaptureTime`` (UTC) in
``ImageDescription``. Heading: ``GPSImgDirection`` (``GPSImgDirectionRef`` T or M) or the
Mapillary app's ``MAPCompassHeading.TrueHeading``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from fractions import Fraction
from pathlib import Path
from typing import Any

import exifread

QUARTER_HOUR_S = 900
#: FocalPlaneResolutionUnit -> millimetres per unit (EXIF: 2 inch, 3 cm, 4 mm, 5 um)
PLANE_UNIT_MM = {2: 25.4, 3: 10.0, 4: 1.0, 5: 0.001}


@dataclass(slots=True)
class PhotoMeta:
    path: Path
    lat_deg: float | None = None
    lon_deg: float | None = None
    height_msl_m: float | None = None
    h_err_m: float | None = None
    dop: float | None = None
    t_ns: int | None = None
    time_source: str = ""
    utc_offset_s: int | None = None  # the offset assumed, when EXIF gave none
    heading_deg: float | None = None
    heading_reference: str = "true"
    focal_mm: float | None = None
    focal_35mm: float | None = None
    plane_px_per_mm: float | None = None
    width: int | None = None
    height: int | None = None
    orientation: int = 1
    model: str = ""


def _num(v: Any) -> float:
    if hasattr(v, "num") and hasattr(v, "den"):
        return float(Fraction(int(v.num), int(v.den))) if int(v.den) else float("nan")
    return float(v)


def _values(tags: dict[str, Any], name: str) -> list[Any] | None:
    tag = tags.get(name)
    if tag is None:
        return None
    vals = tag.values
    return list(vals) if isinstance(vals, (list, tuple)) else [vals]


def _first(tags: dict[str, Any], name: str) -> float | None:
    vals = _values(tags, name)
    if not vals or isinstance(vals[0], str):
        return None
    x = _num(vals[0])
    return x if x == x else None  # NaN (a 0 denominator) is absent


def _text(tags: dict[str, Any], name: str) -> str:
    tag = tags.get(name)
    return "" if tag is None else str(tag.printable if hasattr(tag, "printable") else tag).strip()


def _dms(tags: dict[str, Any], name: str, ref_name: str, negative: str) -> float | None:
    vals = _values(tags, name)
    if not vals or len(vals) < 3 or isinstance(vals[0], str):
        return None
    d, m, s = (_num(v) for v in vals[:3])
    deg = d + m / 60.0 + s / 3600.0
    return -deg if _text(tags, ref_name).upper().startswith(negative) else deg


def _parse_offset(text: str) -> int | None:
    """``+02:00`` -> 7200 s."""
    text = text.strip()
    if len(text) != 6 or text[0] not in "+-" or text[3] != ":":
        return None
    try:
        s = int(text[1:3]) * 3600 + int(text[4:6]) * 60
    except ValueError:
        return None
    return -s if text[0] == "-" else s


def _local_time(tags: dict[str, Any]) -> tuple[datetime, int] | None:
    """``DateTimeOriginal`` as a naive datetime plus its sub-second nanoseconds."""
    text = _text(tags, "EXIF DateTimeOriginal") or _text(tags, "Image DateTime")
    try:
        dt = datetime.strptime(text[:19], "%Y:%m:%d %H:%M:%S")
    except ValueError:
        return None
    sub = _text(tags, "EXIF SubSecTimeOriginal").strip("\x00 ")
    ns = int(sub.ljust(9, "0")[:9]) if sub.isdigit() else 0
    return dt, ns


def _gps_time(tags: dict[str, Any]) -> datetime | None:
    date = _text(tags, "GPS GPSDate")
    hms = _values(tags, "GPS GPSTimeStamp")
    if not date or not hms or len(hms) < 3 or isinstance(hms[0], str):
        return None
    try:
        day = datetime.strptime(date[:10].replace("-", ":"), "%Y:%m:%d").replace(tzinfo=UTC)
    except ValueError:
        return None
    h, m, s = (_num(v) for v in hms[:3])
    return day + timedelta(seconds=h * 3600 + m * 60 + s)


def _epoch_ns(dt: datetime) -> int:
    delta = dt - datetime(1970, 1, 1, tzinfo=UTC)
    return (delta.days * 86_400 + delta.seconds) * 10**9 + delta.microseconds * 1000


def _positive(value: Any) -> float | None:
    """A finite number > 0 from a JSON value (a number or its text), else None."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        return None
    return x if 0.0 < x < float("inf") else None


def _mapillary(tags: dict[str, Any]) -> dict[str, Any]:
    """The Mapillary app's JSON description (``MAPCaptureTime``, ``MAPCompassHeading``)."""
    text = _text(tags, "Image ImageDescription")
    if not text.startswith("{"):
        return {}
    try:
        doc = json.loads(text)
    except json.JSONDecodeError:
        return {}
    return doc if isinstance(doc, dict) else {}


def _set_time(meta: PhotoMeta, tags: dict[str, Any], desc: dict[str, Any]) -> None:
    local = _local_time(tags)
    gps = _gps_time(tags)
    offset = _parse_offset(_text(tags, "EXIF OffsetTimeOriginal"))
    if local is not None:
        dt, sub_ns = local
        if offset is None and gps is not None:
            raw = (dt.replace(tzinfo=UTC) - gps).total_seconds()
            offset = round(raw / QUARTER_HOUR_S) * QUARTER_HOUR_S
            meta.utc_offset_s, meta.time_source = offset, "DateTimeOriginal+GPS offset"
        elif offset is None:
            offset, meta.utc_offset_s, meta.time_source = 0, 0, "DateTimeOriginal as UTC"
        else:
            meta.time_source = "DateTimeOriginal"
        meta.t_ns = _epoch_ns(dt.replace(tzinfo=UTC)) - offset * 10**9 + sub_ns
    elif gps is not None:
        meta.t_ns, meta.time_source = _epoch_ns(gps), "GPSTimeStamp"
    elif isinstance(desc.get("MAPCaptureTime"), str):
        try:
            dt = datetime.strptime(desc["MAPCaptureTime"], "%Y_%m_%d_%H_%M_%S_%f")
        except ValueError:
            return
        meta.t_ns, meta.time_source = _epoch_ns(dt.replace(tzinfo=UTC)), "MAPCaptureTime"


def read_photo(path: Path) -> PhotoMeta:
    """Read the EXIF of one JPEG (``OSError`` when it cannot be read)."""
    with path.open("rb") as f:
        tags: dict[str, Any] = exifread.process_file(f, details=False)
    meta = PhotoMeta(path=path)
    meta.lat_deg = _dms(tags, "GPS GPSLatitude", "GPS GPSLatitudeRef", "S")
    meta.lon_deg = _dms(tags, "GPS GPSLongitude", "GPS GPSLongitudeRef", "W")
    alt = _first(tags, "GPS GPSAltitude")
    if alt is not None:
        below = _values(tags, "GPS GPSAltitudeRef")
        meta.height_msl_m = -alt if below and below[0] == 1 else alt
    # GPSHPositioningError (EXIF 2.31, tag 0x001F): exifread 3 does not name it
    meta.h_err_m = _first(tags, "GPS GPSHPositioningError") or _first(tags, "GPS Tag 0x001F")
    meta.dop = _first(tags, "GPS GPSDOP")
    desc = _mapillary(tags)
    if meta.h_err_m is None:  # the Mapillary app's horizontal accuracy (metres, as text)
        meta.h_err_m = _positive(desc.get("MAPGPSAccuracyMeters"))
    _set_time(meta, tags, desc)
    meta.heading_deg = _first(tags, "GPS GPSImgDirection")
    if meta.heading_deg is not None:
        meta.heading_reference = ("magnetic" if _text(tags, "GPS GPSImgDirectionRef")
                                  .upper().startswith("M") else "true")
    elif isinstance(desc.get("MAPCompassHeading"), dict):
        true_heading = desc["MAPCompassHeading"].get("TrueHeading")
        if isinstance(true_heading, (int, float)):
            meta.heading_deg, meta.heading_reference = float(true_heading), "true"
    meta.focal_mm = _first(tags, "EXIF FocalLength")
    meta.focal_35mm = _first(tags, "EXIF FocalLengthIn35mmFilm")
    res = _first(tags, "EXIF FocalPlaneXResolution")
    unit = _values(tags, "EXIF FocalPlaneResolutionUnit")
    if res and unit and unit[0] in PLANE_UNIT_MM:
        meta.plane_px_per_mm = res / PLANE_UNIT_MM[unit[0]]
    w, h = _first(tags, "EXIF ExifImageWidth"), _first(tags, "EXIF ExifImageLength")
    meta.width, meta.height = (int(w), int(h)) if w and h else (None, None)
    ori = _values(tags, "Image Orientation")
    meta.orientation = int(ori[0]) if ori and isinstance(ori[0], int) else 1
    names = (_text(tags, "Image Make"), _text(tags, "Image Model")) if "Image Model" in tags \
        else (str(desc.get("MAPDeviceMake", "")), str(desc.get("MAPDeviceModel", "")))
    meta.model = " ".join(x for x in names if x)
    return meta
