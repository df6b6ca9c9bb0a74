"""A track file beside a video (GPX or NMEA) -> :class:`.mp4_recording.Fixes` on UTC.

GPX: :mod:`.gpx`; NMEA: :mod:`.nmea` (also what BlackVue keeps in its ``gps `` box). The kind
is told by the content (``<`` starts GPX; ``$`` or ``[`` starts NMEA, or an RMC / GGA
sentence within the first 4 kB), not the name. Every fix of a
track file has a fix (GPX ``fix`` none and NMEA status V / quality 0 are dropped); what was
skipped is an :class:`Assumption` (``gpx_points_skipped``, ``nmea_lines_skipped``). Fixes with
the same time are kept once (the first).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from hdmap.bundle.importers.gpx import GpxError, read_gpx
from hdmap.bundle.importers.mp4 import mp4_error
from hdmap.bundle.importers.mp4_recording import Fixes
from hdmap.bundle.importers.nmea import NmeaFixes, NmeaLog, parse_lines
from hdmap.bundle.importers.nmea import fixes as nmea_fixes
from hdmap.bundle.importers.recording import Assumption
from hdmap.bundle.model import F64, I64

MAX_TRACK_BYTES = 256 * 1024 * 1024
#: what a GPX point's time must be to be used (:mod:`.gpx`)
USABLE_TIME = "a readable xsd:dateTime between 2000 and 2100 UTC"
NMEA_ADDRESS = re.compile(rb"\$[A-Z]{2}(RMC|GGA),")  # a logger's header lines may come first


def track_kind(head: bytes) -> str | None:
    """``gpx``, ``nmea`` or None from a file's first bytes."""
    text = head.lstrip(b"\xef\xbb\xbf \t\r\n")
    if text.startswith(b"<"):
        return "gpx"
    if text.startswith((b"$", b"[")) or NMEA_ADDRESS.search(head):
        return "nmea"
    return None


def heights(height_m: F64, what: str, assumed: list[Assumption]) -> F64:
    """``height_m`` with NaN as 0 m (said in ``assumed``)."""
    missing = ~np.isfinite(height_m)
    if missing.any():
        assumed.append(Assumption("height_assumed", f"{int(missing.sum())} of {len(height_m)} "
                                  f"{what} have no height: 0 m"))
    return np.where(missing, 0.0, height_m)


def _unique(utc_ns: I64) -> I64:
    """Indices of the first fix of each distinct time, in time order."""
    return np.asarray(np.unique(utc_ns, return_index=True)[1], dtype=np.int64)


def fixes_from_nmea(fx: NmeaFixes, media_ns: I64, provider: str,
                    assumed: list[Assumption]) -> Fixes:
    """``fx`` as :class:`Fixes` (media time ``media_ns``), heights and accuracy said."""
    above_msl = bool(fx.height_above_msl.any())
    return Fixes(media_ns=media_ns, lat_deg=fx.lat_deg, lon_deg=fx.lon_deg,
                 alt_m=heights(fx.height_m, "fixes (RMC has no altitude)", assumed),
                 speed_mps=fx.speed_mps, fixed=np.ones(len(fx), bool), utc_ns=fx.utc_ns,
                 h_acc_m=np.full(len(fx), np.nan), dop=fx.hdop, above_msl=above_msl,
                 provider=provider)


def skipped_lines(log: NmeaLog, assumed: list[Assumption]) -> None:
    if log.skipped():
        assumed.append(Assumption("nmea_lines_skipped", log.skipped_detail()))


def read_nmea(path: Path, data: bytes, reference_ms: int | None,
              assumed: list[Assumption]) -> Fixes:
    log = parse_lines(data.decode("ascii", "replace").splitlines())
    skipped_lines(log, assumed)
    fx = nmea_fixes(log, reference_ms)
    timed = fx.utc_ns >= 0
    if len(fx) and not timed.any():
        raise mp4_error("track_no_time", f"the NMEA track's {len(fx)} fixes have no date: it "
                        "has no RMC sentence and the video no creation time", path,
                        "record RMC sentences too (they carry the date), or convert the track "
                        "to GPX")
    if not timed.all():
        assumed.append(Assumption("nmea_lines_skipped", f"{int((~timed).sum())} GGA fixes "
                                  "before any date left out"))
    keep = np.flatnonzero(timed)
    keep = keep[_unique(fx.utc_ns[keep])]
    sub = fx.subset(keep)
    return fixes_from_nmea(sub, sub.utc_ns.copy(), f"NMEA {fx.kinds or 'track'}", assumed)


def read_gpx_fixes(path: Path, assumed: list[Assumption]) -> Fixes:
    try:
        pts = read_gpx(path)
    except GpxError as exc:
        raise mp4_error("track_unreadable", f"not a GPX track hdmap reads: {exc}", path,
                        "pass a GPX 1.0 / 1.1 file with <trkpt> points, or an NMEA log") from exc
    if pts.without_time or pts.no_fix or pts.bad_position:
        assumed.append(Assumption("gpx_points_skipped", f"{pts.without_time} track points "
                                  f"without a usable time ({USABLE_TIME}), {pts.no_fix} with "
                                  f"<fix>none</fix>, {pts.bad_position} with a lat / lon that "
                                  "is no coordinate (NaN, infinite or out of range)"))
    if not len(pts) and pts.without_time:
        raise mp4_error("track_no_time", f"none of the GPX track's {pts.without_time} points "
                        f"has a usable <time> ({USABLE_TIME})", path,
                        "export the track with times (a route or a drawn track has none; a "
                        "logger without a GPS lock writes 0001-01-01 or 1970)")
    keep = _unique(pts.utc_ns)
    ele = pts.ele_m[keep]
    if np.isfinite(ele).any():
        assumed.append(Assumption("height_above_msl", "GPX <ele> (devices write it above sea "
                                  "level; GPX names no datum)"))
    return Fixes(media_ns=pts.utc_ns[keep].copy(), lat_deg=pts.lat_deg[keep],
                 lon_deg=pts.lon_deg[keep], alt_m=heights(ele, "GPX points", assumed),
                 speed_mps=pts.speed_mps[keep], fixed=np.ones(len(keep), bool),
                 utc_ns=pts.utc_ns[keep], h_acc_m=np.full(len(keep), np.nan),
                 dop=pts.hdop[keep], provider="GPX track")  # height_above_msl said above


def read_track_file(path: Path, reference_ms: int | None) -> tuple[Fixes, list[Assumption]]:
    """The fixes of the GPX or NMEA file ``path`` on UTC (``media_ns`` = ``utc_ns`` until the
    caller puts them on the video's clock). ``reference_ms`` dates GGA-only NMEA logs."""
    assumed: list[Assumption] = []
    try:
        if path.stat().st_size > MAX_TRACK_BYTES:
            raise mp4_error("track_unreadable", f"the track file has {path.stat().st_size} "
                            f"bytes, more than {MAX_TRACK_BYTES}", path,
                            "cut the track to the video's time span")
        data = path.read_bytes()
    except OSError as exc:
        raise mp4_error("track_unreadable", f"cannot read the track ({exc.strerror})", path,
                        "check the path given with --track") from exc
    kind = track_kind(data[:4096])
    if kind is None:
        raise mp4_error("track_unreadable", "neither GPX (XML) nor NMEA ($GPRMC, ...) text",
                        path, "pass a .gpx or an NMEA log (.nmea) with --track")
    out = (read_gpx_fixes(path, assumed) if kind == "gpx"
           else read_nmea(path, data, reference_ms, assumed))
    return out, assumed
