"""A video plus a separate track (``clip.mp4`` + ``clip.gpx`` / ``clip.nmea``, as many
dashcams and phone apps write them) -> :class:`Recording`.

The track's times are UTC; the video's frames are timed by its media clock from its start,
and the start is the MP4's ``mvhd`` creation time: seconds since 1904-01-01, UTC by the
standard, but often the camera's local time, and of 1 s resolution. Where the start is:

- ``--clock-offset-s S`` given (``|S|`` at most :data:`MAX_CLOCK_OFFSET_S`, 100 years, else
  ``import.clock_offset_invalid``): the creation time + S (S = UTC - the camera's clock: -7200 for
  a camera on UTC+2); an MP4 without a creation time: the track's first fix + S;
- else, with a creation time: the creation time shifted by the time-zone offset (UTC-12 to
  UTC+14 in steps of 15 minutes, 0 first) under which the track covers most of the video;
  a tie goes to the smallest shift (UTC first);
- else (no creation time): the track's first fix.

With ``--refine-offset`` that start is then corrected by the track's speed against the
video's optical flow (:mod:`.flow_offset`). Either way ``clock_offset_assumed`` says what was
taken; a start under which the track does not
overlap the video at all is ``import.track_outside_video`` (the message gives both spans and
the offset that would line up their starts). Frames outside the track's span are left out of
``frames.csv`` (``frames_outside_track``), fixes more than :data:`MARGIN_NS` outside the
video's span are not written.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hdmap.bundle.importers.camera import from_fov
from hdmap.bundle.importers.flow_offset import estimate_shift, flow_rate, track_speed
from hdmap.bundle.importers.mp4 import (
    MP4_SUFFIXES,
    Movie,
    duration_ns,
    movie_model,
    mp4_error,
)
from hdmap.bundle.importers.mp4 import Track as MediaTrack
from hdmap.bundle.importers.mp4_recording import (
    Fixes,
    Telemetry,
    frames_within_track,
    to_recording,
    utc_text,
)
from hdmap.bundle.importers.recording import Assumption, Recording
from hdmap.bundle.importers.sidetrack import read_track_file
from hdmap.bundle.validate import PLAUSIBLE_T_NS
from hdmap.errors import BundleError

TRACK_SUFFIXES = (".gpx", ".nmea", ".nma")
#: time-zone offsets (seconds east of UTC) tried for a creation time in local time
ZONES_S = sorted(range(-12 * 3600, 14 * 3600 + 1, 900), key=abs)
MARGIN_NS = 5 * 10**9
Y2000_UNIX_S = 946_684_800
#: the largest ``--clock-offset-s``: 100 years, the span of the times a bundle may hold
#: (2000..2100, :data:`hdmap.bundle.validate.PLAUSIBLE_T_NS`): a larger offset moves any start
#: out of that span (a camera clock reset to 2000-01-01 is still in), and every start + offset
#: stays well inside int64 nanoseconds and Python's datetime
MAX_CLOCK_OFFSET_S = (PLAUSIBLE_T_NS[1] - PLAUSIBLE_T_NS[0]) // 10**9  # 3_155_760_000


def sidecar_track(video: Path) -> Path | None:
    """``clip.gpx`` / ``clip.nmea`` (any case) beside ``clip.mp4``, if there is one."""
    if video.suffix.lower() not in MP4_SUFFIXES:
        return None
    for p in sorted(video.parent.glob(f"{video.stem}.*")):
        if p.suffix.lower() in TRACK_SUFFIXES and p.is_file():
            return p
    return None


def overlap_ns(start_ns: int, length_ns: int, t0_ns: int, t1_ns: int) -> int:
    """How long [start, start + length] and [t0, t1] overlap (0 if they do not)."""
    return max(0, min(start_ns + length_ns, t1_ns) - max(start_ns, t0_ns))


def _outside(what: str, start_ns: int, length_ns: int, t0: int, t1: int, base_ns: int,
             path: Path) -> BundleError:
    return mp4_error(
        "track_outside_video", f"the track ({utc_text(t0)} to {utc_text(t1)} UTC) does not "
        f"overlap the video ({what}: {utc_text(start_ns)} to {utc_text(start_ns + length_ns)})",
        path, "check that the track belongs to this video; if it does, its clock is off: "
        f"--clock-offset-s {(t0 - base_ns) / 1e9:.0f} lines up the video's start with the "
        "track's first fix")


def video_start_ns(movie: Movie, video: MediaTrack, track_utc_ns: np.ndarray,
                   clock_offset_s: float | None, track_path: Path) -> tuple[int, Assumption]:
    """The video's first frame on Unix time (ns) and what was taken (module docstring)."""
    length = duration_ns(video)
    t0, t1 = int(track_utc_ns.min()), int(track_utc_ns.max())
    created = movie.creation_unix_s
    created_ns = created * 10**9 if created is not None and created > Y2000_UNIX_S else None
    if clock_offset_s is not None and not (math.isfinite(clock_offset_s)
                                           and abs(clock_offset_s) <= MAX_CLOCK_OFFSET_S):
        raise mp4_error("clock_offset_invalid", f"--clock-offset-s {clock_offset_s:g} is not a "
                        f"number of seconds between -{MAX_CLOCK_OFFSET_S} and "
                        f"{MAX_CLOCK_OFFSET_S} (100 years)", track_path,
                        "give the offset in seconds, e.g. --clock-offset-s -7200 for a camera "
                        "clock on UTC+2")
    if clock_offset_s is not None:
        base, what = ((created_ns, f"the MP4 creation time {utc_text(created_ns)}")
                      if created_ns is not None else (t0, "the track's first fix"))
        start = base + round(clock_offset_s * 1e9)
        if not overlap_ns(start, length, t0, t1):
            raise _outside(f"{what} + --clock-offset-s {clock_offset_s:g}", start, length,
                           t0, t1, base, track_path)
        return start, Assumption("clock_offset_assumed", f"video start = {what} + "
                                 f"{clock_offset_s:g} s (--clock-offset-s)")
    if created_ns is None:
        return t0, Assumption("clock_offset_assumed", "the MP4 has no creation time (mvhd): "
                              f"the video assumed to start at the track's first fix, "
                              f"{utc_text(t0)} UTC; set it with --clock-offset-s")
    cover = {z: overlap_ns(created_ns - z * 10**9, length, t0, t1) for z in ZONES_S}
    best = max(ZONES_S, key=lambda z: cover[z])  # ZONES_S is sorted by |z|: ties go to UTC
    if not cover[best]:
        raise _outside("the MP4 creation time read as UTC, nor shifted by any time zone",
                       created_ns, length, t0, t1, created_ns, track_path)
    ties = [z for z in ZONES_S if z != best and cover[z] == cover[best]]
    zone = "UTC" if best == 0 else f"local time UTC{best / 3600:+g} h"
    detail = (f"video start = the MP4 creation time {utc_text(created_ns)} read as {zone} "
              f"(clock offset {-best} s; 1 s resolution): the track covers "
              f"{cover[best] / max(length, 1):.0%} of the video")
    if ties:
        detail += (f"; it covers as much at {len(ties)} other time-zone shifts: set "
                   "--clock-offset-s if the camera's clock was not on UTC")
    return created_ns - best * 10**9, Assumption("clock_offset_assumed", detail)


def refine_start(movie: Movie, video: MediaTrack, start_ns: int, how: Assumption,
                 fixes: Fixes) -> tuple[int, Assumption]:
    """``start_ns`` corrected by the track's speed against the video's optical flow
    (:mod:`.flow_offset`), and ``how`` with what that found."""
    flow_t, flow = flow_rate(movie.path, video.start_ns())
    speed_t, speed = track_speed(fixes.utc_ns, fixes.lat_deg, fixes.lon_deg)
    got = estimate_shift(flow_t, flow, start_ns, speed_t, speed)
    if got.shift_ns is None:
        return start_ns, Assumption(how.code, f"{how.detail}; not refined by optical flow "
                                    f"({got.why})")
    return start_ns + got.shift_ns, Assumption(how.code, (
        f"{how.detail}; refined by optical flow against the track's speed: "
        f"{got.shift_ns / 1e9:+.1f} s (r = {got.r:.2f} over {got.samples} samples)"))


def import_video_track(movie: Movie, track_path: Path, clock_offset_s: float | None,
                       fov_deg: float | None, refine: bool = False) -> Recording:
    video = movie.video()
    if video is None:
        raise mp4_error("no_video_track", "the file has no video track", movie.path,
                        "pass the camera's original video file")
    if fov_deg is None:
        raise mp4_error("no_intrinsics", "a video with a separate track records no lens or "
                        "focal length", movie.path,
                        "give the camera's horizontal field of view with --fov-deg")
    created = movie.creation_unix_s
    fixes, assumed = read_track_file(track_path, created * 1000 if created else None)
    if len(fixes) < 2:
        raise mp4_error("no_gps_fix", f"the track has {len(fixes)} fixes with a time; a track "
                        "needs at least two" + "".join(
                            f" ({a.detail})" for a in assumed if a.code.endswith("_skipped")),
                        track_path, "pass the track recorded with this video (with a GPS "
                        "fix: NMEA status A / GGA quality >= 1)")
    start, how = video_start_ns(movie, video, fixes.utc_ns, clock_offset_s, track_path)
    if refine:
        start, how = refine_start(movie, video, start, how, fixes)
    near = ((fixes.utc_ns >= start - MARGIN_NS)
            & (fixes.utc_ns <= start + duration_ns(video) + MARGIN_NS))
    if not near.any():  # a gap in the track across the whole video: the fixes around it
        at = int(np.searchsorted(fixes.utc_ns, start))
        near[max(at - 1, 0):at + 1] = True
    near = _with_neighbours(near)
    f = Fixes(media_ns=fixes.utc_ns[near] - start, lat_deg=fixes.lat_deg[near],
              lon_deg=fixes.lon_deg[near], alt_m=fixes.alt_m[near],
              speed_mps=fixes.speed_mps[near], fixed=fixes.fixed[near],
              utc_ns=fixes.utc_ns[near], h_acc_m=fixes.h_acc_m[near], dop=fixes.dop[near],
              above_msl=fixes.above_msl, provider=fixes.provider)
    k, why = from_fov(video.width, video.height, fov_deg)
    tel = Telemetry(source="video_track", model=movie_model(movie, "video camera"), fixes=f,
                    assumed=assumed)
    rec = to_recording(movie, tel, k, why, clock=(start, how))
    rec.sources = [movie.path.name, track_path.name]
    return frames_within_track(rec, track_path)


def _with_neighbours(mask: np.ndarray) -> np.ndarray:
    """``mask`` widened by one element on each side of every run (the fixes that bracket the
    video's start and end)."""
    out = mask.copy()
    out[:-1] |= mask[1:]
    out[1:] |= mask[:-1]
    return out
