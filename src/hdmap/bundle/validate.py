"""``hdmap validate``: every content rule of bundle format v1, each with a stable code.

Codes (see docs/bundle-format.md for the full table): ``bundle.*`` (files), ``zip.*``,
``manifest.*``, ``intrinsics.*``, ``csv.*`` (headers and values), ``<stream>.duplicate_time``,
``<stream>.non_monotonic_time``, ``gnss.lat_out_of_range``, ``gnss.lon_out_of_range``,
``gnss.gap``, ``orientation.bad_quaternion``, ``frames.outside_gnss_span``,
``frames.unreadable_image``, ``frames.wrong_size``, ``frames.video_*``, ``gnsslogger.*``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hdmap.bundle.images import decode_frame, video_frame_count, video_size
from hdmap.bundle.model import Frames, GnssTrack, Session, Stream
from hdmap.bundle.open import ReadOptions, load_session
from hdmap.errors import BundleError, Problem

IMAGE_SAMPLE = 50  # frames decoded per bundle (first, last and evenly spaced between)
OUTSIDE_SPAN_ERROR_FRACTION = 0.5


@dataclass(slots=True)
class Report:
    path: str
    problems: list[Problem] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not any(p.severity == "error" for p in self.problems)

    def to_dict(self) -> dict[str, Any]:
        return {"path": self.path, "ok": self.ok, "summary": self.summary,
                "problems": [p.to_dict() for p in self.problems]}


def validate(path: str | Path, options: ReadOptions | None = None) -> tuple[Report, Session | None]:
    """Read and check ``path``; returns the report and the session (None if unreadable)."""
    options = options or ReadOptions()
    report = Report(path=str(path))
    try:
        session = load_session(path, options)
    except BundleError as exc:
        report.problems.extend(exc.problems)
        return report, None
    report.problems.extend(session.problems)
    report.problems.extend(check_session(session, options))
    report.summary = summarize(session, options)
    return report, session


def read_session(path: str | Path, options: ReadOptions | None = None) -> Session:
    """A valid :class:`Session`, or :class:`BundleError` listing every error found."""
    report, session = validate(path, options)
    errors = [p for p in report.problems if p.severity == "error"]
    if errors or session is None:
        raise BundleError(errors)
    return session


def check_session(session: Session, options: ReadOptions) -> list[Problem]:
    out: list[Problem] = []
    for name, stream in session.streams().items():
        if isinstance(stream, GnssTrack):
            for prov in stream.providers():
                out += _time_order(stream.select(stream.provider == prov), name)
        else:
            out += _time_order(stream, name)
    if session.gnss is not None:
        out += _gnss(session.gnss, session.frames, options)
    att = session.attitude
    if att is not None and att.convention.startswith("quat") and len(att):
        norm = np.linalg.norm(att.values, axis=1)
        for i in np.flatnonzero(np.abs(norm - 1.0) > 0.01)[:20]:
            out.append(Problem("orientation.bad_quaternion", f"quaternion norm is {norm[i]:.4f}",
                               file=att.file, row=int(att.line[i]),
                               hint="write unit quaternions (w, x, y, z)"))
    if session.intrinsics is not None:
        k = session.intrinsics
        if not (0 <= k.cx <= k.width and 0 <= k.cy <= k.height):
            out.append(Problem(
                "intrinsics.inconsistent", f"principal point ({k.cx}, {k.cy}) lies outside the "
                f"{k.width}x{k.height} image", file="intrinsics.json",
                hint="cx and cy are in pixels of the stored frames"))
    if session.frames is not None:
        out += _frames(session, options)
    return out


def _time_order(stream: Stream, name: str) -> list[Problem]:
    out: list[Problem] = []
    if len(stream) < 2:
        return out
    d = np.diff(stream.t_ns)
    for code, mask, what in ((f"{name}.duplicate_time", d == 0, "repeats the previous time"),
                             (f"{name}.non_monotonic_time", d < 0, "goes back in time")):
        for i in np.flatnonzero(mask)[:20]:
            out.append(Problem(code, f"t={int(stream.t_ns[i + 1])} {what} "
                                     f"(t={int(stream.t_ns[i])})",
                               file=stream.file, row=int(stream.line[i + 1]),
                               hint="write rows in increasing time order, one per instant"))
    return out


def _gnss(gnss: GnssTrack, frames: Frames | None, options: ReadOptions) -> list[Problem]:
    out: list[Problem] = []
    for code, values, limit in (("gnss.lat_out_of_range", gnss.lat_deg, 90.0),
                                ("gnss.lon_out_of_range", gnss.lon_deg, 180.0)):
        for i in np.flatnonzero(np.abs(values) > limit)[:20]:
            out.append(Problem(code, f"{values[i]} is outside [-{limit:g}, {limit:g}] degrees",
                               file=gnss.file, row=int(gnss.line[i]),
                               hint="write WGS84 latitude and longitude in decimal degrees"))
    track = gnss.preferred(options.gnss_provider_preference)
    if len(track) >= 2:
        t = np.sort(track.t_ns)
        gaps = np.diff(t) / 1e9
        for i in np.flatnonzero(gaps > options.max_gnss_gap_s)[:20]:
            inside = 0 if frames is None else int(
                ((frames.t_ns > t[i]) & (frames.t_ns < t[i + 1])).sum())
            out.append(Problem(
                "gnss.gap", f"no {track.provider[0]} fix for {gaps[i]:.1f} s after "
                f"t={int(t[i])} (limit {options.max_gnss_gap_s:g} s); {inside} frames inside",
                file=gnss.file, severity="error" if inside else "warning",
                hint="frames in a GNSS gap cannot be placed; keep GNSS on while recording"))
    return out


def _frames(session: Session, options: ReadOptions) -> list[Problem]:
    frames = session.frames
    assert frames is not None
    out: list[Problem] = []
    gnss = session.gnss.preferred(options.gnss_provider_preference) if session.gnss else None
    if gnss is not None and len(gnss) >= 2 and len(frames):
        lo, hi = gnss.t_ns.min(), gnss.t_ns.max()
        outside = (frames.t_ns < lo) | (frames.t_ns > hi)
        if outside.any():
            frac = outside.mean()
            out.append(Problem(
                "frames.outside_gnss_span", f"{int(outside.sum())} of {len(frames)} frames lie "
                "outside the GNSS time span; they cannot be placed", file=frames.file,
                row=int(frames.line[np.flatnonzero(outside)[0]]),
                severity="error" if frac > OUTSIDE_SPAN_ERROR_FRACTION else "warning",
                hint="start GNSS before the camera, or check the camera clock offset"))
    if options.check_images:
        out += _images(session, frames)
    return out


def _images(session: Session, frames: Frames) -> list[Problem]:
    out: list[Problem] = []
    k = session.intrinsics
    if frames.video is not None:
        count = video_frame_count(frames)
        if count < 0:
            return [Problem("frames.video_unreadable", "video cannot be opened",
                            file=frames.video, hint="encode the video as H.264 or MPEG-4")]
        assert frames.frame_index is not None
        if len(frames) and int(frames.frame_index.max()) >= count:
            out.append(Problem("frames.video_frame_missing", f"frames.csv names frame "
                               f"{int(frames.frame_index.max())} but the video has {count}",
                               file=frames.file, hint="list only frames the video holds"))
        size = video_size(frames)
        if k is not None and size is not None and size != (k.width, k.height):
            out.append(_wrong_size(frames.video, size, k.width, k.height))
        return out
    assert frames.files is not None and frames.fs is not None
    for i, name in enumerate(frames.files):
        if not frames.fs.exists(name):
            out.append(Problem("bundle.missing_file", f"frame file {name!r} is missing",
                               file=frames.file, row=int(frames.line[i]),
                               hint="add the file or drop its row"))
    n = len(frames.files)
    sample = sorted(set(np.linspace(0, n - 1, min(n, IMAGE_SAMPLE)).astype(int).tolist()))
    for i in sample:
        name = frames.files[i]
        if not frames.fs.exists(name):
            continue
        try:
            img = decode_frame(frames, i)
        except BundleError as exc:
            out += exc.problems
            continue
        if k is not None and (img.shape[1], img.shape[0]) != (k.width, k.height):
            out.append(_wrong_size(name, (img.shape[1], img.shape[0]), k.width, k.height))
    return out


def _wrong_size(file: str, size: tuple[int, int], w: int, h: int) -> Problem:
    return Problem("frames.wrong_size", f"image is {size[0]}x{size[1]}, intrinsics say {w}x{h}",
                   file=file, hint="intrinsics must describe the stored frames (after scaling)")


def summarize(session: Session, options: ReadOptions) -> dict[str, Any]:
    """The figures ``hdmap validate`` prints for a readable session."""
    out: dict[str, Any] = {"source": session.source, "session_id": session.session_id or None}
    times = [s.t_ns for s in session.streams().values() if len(s)]
    if times:
        t0 = min(int(t.min()) for t in times)
        t1 = max(int(t.max()) for t in times)
        out["duration_s"] = round((t1 - t0) / 1e9, 3)
    if session.frames is not None and len(session.frames):
        out["frames"] = len(session.frames)
        out["frame_rate_hz"] = _rate(session.frames.t_ns)
    if session.gnss is not None:
        track = session.gnss.preferred(options.gnss_provider_preference)
        out["gnss_fixes"] = len(session.gnss)
        out["gnss_provider"] = str(track.provider[0]) if len(track) else None
        out["gnss_rate_hz"] = _rate(track.t_ns)
        acc = track.h_acc_m[np.isfinite(track.h_acc_m)]
        out["median_h_acc_m"] = round(float(np.median(acc)), 3) if acc.size else None
        gaps: np.ndarray = (np.diff(np.sort(track.t_ns)).astype(np.float64) / 1e9
                            if len(track) > 1 else np.empty(0))
        out["gnss_gaps"] = int((gaps > options.max_gnss_gap_s).sum())
        out["max_gnss_gap_s"] = round(float(gaps.max()), 3) if gaps.size else None
    out["orientation_rows"] = len(session.attitude) if session.attitude is not None else 0
    return out


def _rate(t_ns: np.ndarray) -> float | None:
    if len(t_ns) < 2:
        return None
    span = (int(t_ns.max()) - int(t_ns.min())) / 1e9
    return round((len(t_ns) - 1) / span, 3) if span > 0 else None
