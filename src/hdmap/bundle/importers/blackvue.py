"""A BlackVue dashcam MP4 -> :class:`Recording`.

BlackVue cameras keep their GPS log in a top-level ``free`` box (before ``mdat``) holding a
``gps `` box: text lines ``[<camera ms>]$GPRMC,...*hh`` (the camera's clock in Unix
milliseconds, often the local time, then an NMEA sentence, :mod:`.nmea`), a ``cprt`` box with
the model (``{"model":"DR900X Plus",...}`` or ``Pittasoft Co., Ltd.;DR900S-1CH;...``) and a
``3gf `` box of accelerometer records (not read: its scale is not published).

Times: the camera clock is put on UTC by the median of (RMC date and time - camera ms) over
the valid RMC fixes (GGA-only logs: the GGA time of day nearest the camera clock), and each
fix is timed by its line's camera ms + that offset (as mapillary_tools does). The video is
assumed to start at the earliest camera time in the log (``clock_offset_assumed``; the log
begins when the recording does), its frames timed by the video track from there.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass

import numpy as np

from hdmap.bundle.importers.camera import from_fov
from hdmap.bundle.importers.mp4 import Movie, iter_boxes, mp4_error, read_top_level
from hdmap.bundle.importers.mp4_recording import (
    Telemetry,
    frames_within_track,
    to_recording,
    utc_text,
)
from hdmap.bundle.importers.nmea import NmeaLog, parse_lines
from hdmap.bundle.importers.nmea import fixes as nmea_fixes
from hdmap.bundle.importers.recording import Assumption, Recording
from hdmap.bundle.importers.sidetrack import fixes_from_nmea, skipped_lines
from hdmap.errors import BundleError

MAX_FREE_BYTES = 64 * 1024 * 1024
CAMERA_MS = re.compile(rb"\[(\d{10,16})\]")


@dataclass(slots=True)
class BlackVueLog:
    log: NmeaLog
    first_camera_ms: int
    model: str


def _children(payload: bytes, movie: Movie) -> dict[str, bytes]:
    """The boxes inside a ``free`` payload; {} where it is padding, not boxes."""
    out: dict[str, bytes] = {}
    try:
        for b in iter_boxes(payload, 0, len(payload), movie.path):
            out.setdefault(b.type, payload[b.start:b.end])
    except BundleError:  # padding or another writer's bytes: not a BlackVue log
        return out if "gps " in out else {}
    return out


def model_from_cprt(raw: bytes) -> str:
    text = raw.strip().strip(b"\0").decode("utf-8", "replace").strip()
    try:
        doc = json.loads(text)
    except (ValueError, RecursionError):  # not JSON (the ';' form), or nested past the stack
        doc = None
    if isinstance(doc, dict):
        model = doc.get("model")
        return model.strip() if isinstance(model, str) else ""
    fields = text.split(";")
    return fields[1].strip() if len(fields) >= 2 else ""


def _log_boxes(movie: Movie) -> dict[str, bytes] | None:
    """The boxes of the first top-level ``free`` box that holds a ``gps `` box."""
    for payload in read_top_level(movie.path, "free", MAX_FREE_BYTES):
        boxes = _children(payload, movie)
        if "gps " in boxes:
            return boxes
    return None


def read_blackvue(movie: Movie) -> BlackVueLog | None:
    """The GPS log of a BlackVue MP4, or None where the file has no ``free/gps `` box."""
    boxes = _log_boxes(movie)
    if boxes is None:
        return None
    gps = boxes["gps "]
    stamps = [int(m) for m in CAMERA_MS.findall(gps)]
    if not stamps:
        raise mp4_error("no_gps_time", "the BlackVue GPS log has no [camera time] lines",
                        movie.path, "pass the camera's original file")
    model = model_from_cprt(boxes.get("cprt", b"")) or "BlackVue"
    log = parse_lines(gps.decode("ascii", "replace").splitlines())
    return BlackVueLog(log=log, first_camera_ms=min(stamps),
                       model=model if model.lower().startswith("blackvue") else f"BlackVue {model}")


def is_blackvue(movie: Movie) -> bool:
    return _log_boxes(movie) is not None


def import_blackvue(movie: Movie, fov_deg: float | None = None) -> Recording:
    bv = read_blackvue(movie)
    if bv is None:
        raise mp4_error("no_telemetry", "the file has no BlackVue GPS log (free/gps box)",
                        movie.path, "pass a BlackVue recording made with GPS on")
    if fov_deg is None:
        raise mp4_error("no_intrinsics", "BlackVue records no lens or focal length",
                        movie.path, "give the camera's horizontal field of view with --fov-deg")
    assumed: list[Assumption] = []
    skipped_lines(bv.log, assumed)
    fx = nmea_fixes(bv.log)
    ok = fx.camera_ms >= 0
    if int(ok.sum()) < 2:
        raise mp4_error("no_gps_fix", f"{int(ok.sum())} valid RMC / GGA fixes in the BlackVue "
                        "GPS log; a track needs at least two" + (
                            f" ({bv.log.skipped_detail()})" if bv.log.skipped() else ""),
                        movie.path, "record with GPS on and a view of the sky (wait for the "
                        "GPS lock)")
    dated = ok & (fx.utc_ns >= 0)
    if not dated.any():
        raise mp4_error("no_gps_time", "no fix of the BlackVue GPS log has a UTC time",
                        movie.path, "record with GPS on (RMC sentences carry the date)")
    diff = fx.utc_ns[dated] - fx.camera_ms[dated] * 10**6
    offset = int(np.median(diff))
    spread_ms = float(np.percentile(np.abs(diff - offset), 95)) / 1e6
    source = "RMC date and time" if fx.with_rmc[dated].any() else "GGA time of day"
    camera_ns = fx.camera_ms[ok] * 10**6
    sub = fx.subset(ok)
    sub.utc_ns = camera_ns + offset
    start_ns = bv.first_camera_ms * 10**6
    fixes = fixes_from_nmea(sub, camera_ns - start_ns, f"BlackVue {fx.kinds}", assumed)
    assumed.append(Assumption("clock_offset_estimated", f"camera clock -> UTC from "
                              f"{int(dated.sum())} {source}s, median {offset / 1e9:+.3f} s; 95% "
                              f"within {spread_ms:.0f} ms"))
    how = Assumption("clock_offset_assumed", "the video assumed to start at the first line of "
                     f"the GPS log, {utc_text(start_ns + offset)} UTC")
    video = movie.video()
    width, height = (video.width, video.height) if video is not None else (0, 0)
    k, why = from_fov(width, height, fov_deg)
    tel = Telemetry(source="blackvue", model=bv.model, fixes=fixes, assumed=assumed)
    rec = to_recording(movie, tel, k, why, clock=(start_ns + offset, how))
    return frames_within_track(rec, movie.path)
