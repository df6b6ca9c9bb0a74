"""An MP4 with a telemetry track (GoPro GPMF, CAMM) -> :class:`Recording`: what both share.

The telemetry and the video are timed by one media clock (the MP4's track times). The GNSS
receiver's UTC times put that clock on Unix time: the offset is the median of (UTC time -
media time) over the fixes that carry one, and every stream (frames, GNSS, IMU) is written as
media time + offset (``clock_offset_estimated`` says how many fixes agreed and how closely).
The video is referenced as it is (``video.mp4`` + ``frames.csv`` with frame indices).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from hdmap.bundle.importers.mp4 import Movie, mp4_error
from hdmap.bundle.importers.recording import (
    Assumption,
    Recording,
    Track,
    VideoFrames,
    horizontal_accuracy,
)
from hdmap.bundle.importers.track import track_heading_deg
from hdmap.bundle.model import F64, I64, Intrinsics


@dataclass(slots=True)
class Samples:
    """IMU-like samples on the media clock: ``values`` (N, k) at ``media_ns``."""

    media_ns: I64
    values: F64


@dataclass(slots=True)
class Fixes:
    """GNSS fixes on the media clock; NaN / -1 where the source gives no value."""

    media_ns: I64
    lat_deg: F64
    lon_deg: F64
    alt_m: F64
    speed_mps: F64
    fixed: np.ndarray  # bool: the receiver had a 2D/3D fix
    utc_ns: I64  # -1 where the fix carries no time
    h_acc_m: F64 = field(default_factory=lambda: np.empty(0))  # NaN where not given
    dop: F64 = field(default_factory=lambda: np.empty(0))  # NaN where not given
    above_msl: bool = False
    provider: str = "GPS"

    def __len__(self) -> int:
        return int(self.media_ns.shape[0])


@dataclass(slots=True)
class Telemetry:
    source: str  # "gopro", "camm"
    model: str
    fixes: Fixes
    accel: Samples | None = None  # m/s^2, camera frame (x right, y down, z forward)
    gyro: Samples | None = None  # rad/s, camera frame
    assumed: list[Assumption] = field(default_factory=list)


def media_to_utc_ns(fixes: Fixes, path: Path) -> tuple[int, Assumption]:
    """The offset (ns) from the media clock to Unix time, from the fixes' UTC times."""
    ok = fixes.fixed & (fixes.utc_ns > 0)
    if not ok.any():
        raise mp4_error("no_gps_time", "no GNSS fix carries a UTC time", path,
                        "the camera had no GPS lock while recording; record with GPS on "
                        "and a view of the sky")
    diff = fixes.utc_ns[ok] - fixes.media_ns[ok]
    offset = int(np.median(diff))
    spread_ms = float(np.percentile(np.abs(diff - offset), 95)) / 1e6
    return offset, Assumption("clock_offset_estimated", f"media clock -> UTC from {int(ok.sum())} "
                              f"GNSS times, median; 95% within {spread_ms:.0f} ms")


def _accuracy(f: Fixes, keep: np.ndarray, assumed: list[Assumption]) -> F64:
    n = int(keep.sum())
    h_acc = f.h_acc_m[keep] if len(f.h_acc_m) else np.full(n, np.nan)
    dop = f.dop[keep] if len(f.dop) else np.full(n, np.nan)
    return horizontal_accuracy(h_acc, dop, "fixes", assumed)


def to_recording(movie: Movie, tel: Telemetry, intrinsics: Intrinsics,
                 intrinsics_why: Assumption,
                 clock: tuple[int, Assumption] | None = None) -> Recording:
    """Join ``tel`` with ``movie``'s video track; :class:`BundleError` (``import.no_gps_fix``,
    ``import.no_video_track``, ``import.no_motion``) where they cannot make a bundle.
    ``clock`` (the media clock's offset to Unix time in ns, and how it was found) replaces
    the estimate from the fixes' UTC times (:func:`media_to_utc_ns`)."""
    f, path = tel.fixes, movie.path
    keep = f.fixed & np.isfinite(f.lat_deg) & np.isfinite(f.lon_deg)
    if int(keep.sum()) < 2:
        raise mp4_error("no_gps_fix", f"{int(keep.sum())} of {len(f)} GNSS samples have a fix; "
                        "a track needs at least two", path,
                        "record with GPS on and a view of the sky (wait for the GPS lock)")
    video = movie.video()
    if video is None:
        raise mp4_error("no_video_track", "the file has telemetry but no video track", path,
                        "pass the camera's original video file, not an extracted track")
    offset, how = clock if clock is not None else media_to_utc_ns(f, path)
    assumed = [*tel.assumed, how, intrinsics_why]
    t_ns = f.media_ns[keep] + offset
    order = np.argsort(t_ns, kind="stable")
    lat, lon = f.lat_deg[keep][order], f.lon_deg[keep][order]
    heading = track_heading_deg(lat, lon)
    if not np.isfinite(heading).any():
        raise mp4_error("no_motion", "the camera moved less than 0.5 m between fixes: no "
                        "direction of travel for the heading", path,
                        "import a recording made while moving")
    assumed.append(Assumption("attitude_from_track", f"{len(lat)} fixes; the telemetry's "
                              "orientation is not used"))
    h_acc = _accuracy(f, keep, assumed)[order]
    if f.above_msl:
        assumed.append(Assumption("height_above_msl", "the receiver's altitude above sea level"))
    track = Track(t_ns=t_ns[order], lat_deg=lat, lon_deg=lon, height_m=f.alt_m[keep][order],
                  h_acc_m=h_acc, speed_mps=f.speed_mps[keep][order],
                  bearing_deg=np.full(len(lat), np.nan), provider=f.provider)
    rec = Recording(source=tel.source, device_model=tel.model, track=track,
                    frames=VideoFrames(t_ns=video.start_ns() + offset, video=path),
                    intrinsics=intrinsics, attitude_t_ns=track.t_ns, heading_deg=heading,
                    assumed=assumed, sources=[path.name])
    for name, s in (("accel", tel.accel), ("gyro", tel.gyro)):
        if s is not None and len(s.media_ns):
            o = np.argsort(s.media_ns, kind="stable")
            setattr(rec, f"{name}_t_ns", s.media_ns[o] + offset)
            setattr(rec, "accel_mps2" if name == "accel" else "gyro_radps", s.values[o, :3])
    return rec


def frames_within_track(rec: Recording, path: Path) -> Recording:
    """``rec`` with only the video frames inside the track's time span listed (the video stays
    whole; ``frames_outside_track`` says how many were left out); ``import.track_outside_video``
    when none is inside."""
    frames = rec.frames
    assert isinstance(frames, VideoFrames)
    lo, hi = int(rec.track.t_ns.min()), int(rec.track.t_ns.max())
    inside = (frames.t_ns >= lo) & (frames.t_ns <= hi)
    if not inside.any():
        raise mp4_error("track_outside_video", f"no video frame lies within the track's time "
                        f"span ({utc_text(lo)} to {utc_text(hi)} UTC; the frames: "
                        f"{utc_text(int(frames.t_ns[0]))} to {utc_text(int(frames.t_ns[-1]))})",
                        path, "check that the track belongs to this video, and its clock "
                        "offset (--clock-offset-s)")
    if not inside.all():
        index = np.flatnonzero(inside)
        rec.frames = VideoFrames(t_ns=frames.t_ns[index], video=frames.video,
                                 frame_index=index.astype(np.int64))
        rec.assumed.append(Assumption("frames_outside_track", f"{int((~inside).sum())} of "
                                      f"{len(inside)} frames (before the first or after the "
                                      "last fix) left out of frames.csv"))
    return rec


def utc_text(t_ns: int) -> str:
    """``t_ns`` as ``YYYY-MM-DD HH:MM:SS.mmm`` (UTC)."""
    return datetime.fromtimestamp(t_ns / 1e9, tz=UTC).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]
