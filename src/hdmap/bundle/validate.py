"""``hdmap validate``: every content rule of bundle format v1, each with a stable code.

Codes (see docs/bundle-format.md for the full table): ``bundle.*`` (files), ``zip.*``,
``manifest.*``, ``intrinsics.*``, ``csv.*`` (headers and values), ``<stream>.duplicate_time``,
``<stream>.non_monotonic_time``, ``gnss.lat_out_of_range``, ``gnss.lon_out_of_range``,
``gnss.gap``, ``orientation.bad_quaternion``, ``frames.outside_gnss_span``,
``frames.unreadable_image``, ``frames.wrong_size``, ``frames.video_*``, ``gnsslogger.*``;
plausibility: ``<stream>.empty``, ``<stream>.time_out_of_range`` (outside 2000..2100),
``accel.wrong_unit`` (g for m/s^2), ``gyro.wrong_unit`` (deg/s for rad/s), ``mag.wrong_unit``,
``orientation.out_of_range``, ``gnss.bad_accuracy``, ``gnss.height_out_of_range``,
``manifest.bad_mount``; ``import.*`` (what an imported recording lacked). Every message is
escaped and bounded before it is returned.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hdmap.bundle.browser import browser_problems
from hdmap.bundle.imported import import_problems
from hdmap.bundle.model import (
    AttitudeTrack,
    Frames,
    GnssTrack,
    Session,
    Stream,
    Vector3Stream,
)
from hdmap.bundle.open import ReadOptions, load_session
from hdmap.bundle.textcheck import clean_problems
from hdmap.bundle.validate_frames import frame_problems
from hdmap.errors import BundleError, Problem

#: plausible recording times, t_ns (2000-01-01 .. 2100-01-01 UTC)
PLAUSIBLE_T_NS = (946_684_800 * 10**9, 4_102_444_800 * 10**9)
REQUIRED_STREAMS = ("gnss", "orientation", "frames")
UNIT_MIN_ROWS = 10  # unit checks need this many rows
G_MPS2 = 9.80665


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
    report.problems.extend(clean_problems(check_session(session, options)))
    report.summary = summarize(session, options)
    return report, session


def read_session(path: str | Path, options: ReadOptions | None = None) -> Session:
    """A valid :class:`Session`, or :class:`BundleError` listing every error found."""
    return read_session_warned(path, options)[0]


def read_session_warned(path: str | Path, options: ReadOptions | None = None
                        ) -> tuple[Session, list[Problem]]:
    """:func:`read_session` that also returns the bundle's warnings (the same single
    validation as ``hdmap validate``: ``import.*``, ``browser.*``, ``gnss.gap`` ...), in the
    order found, for the job to keep."""
    report, session = validate(path, options)
    errors = [p for p in report.problems if p.severity == "error"]
    if errors or session is None:
        raise BundleError(errors)
    return session, [p for p in report.problems if p.severity != "error"]


def check_session(session: Session, options: ReadOptions) -> list[Problem]:
    out: list[Problem] = []
    for name, stream in session.streams().items():
        out += _plausible_times(stream, name, session.source)
    out += _units(session)
    out += _mount(session.manifest)
    out += browser_problems(session.manifest)
    out += import_problems(session.manifest)
    for name, stream in session.streams().items():
        if isinstance(stream, GnssTrack):
            for prov in stream.providers():
                out += _time_order(stream.select(stream.provider == prov), name)
        else:
            out += _time_order(stream, name)
    if session.gnss is not None:
        out += _gnss(session.gnss, session.frames, options, session.source == "native")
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
        out += frame_problems(session, options)
    return out


def _plausible_times(stream: Stream, name: str, source: str) -> list[Problem]:
    """``<stream>.empty`` (no rows) and ``<stream>.time_out_of_range`` (outside 2000..2100)."""
    if not len(stream):
        required = name in REQUIRED_STREAMS
        return [Problem(
            f"{name}.empty", "the stream has no usable rows" + (
                f" ({stream.skipped} skipped as damaged)" if stream.skipped else
                " (a header only)"), file=stream.file,
            severity="error" if required or source == "native" else "warning",
            hint="record the stream, or leave its file out" if not required
            else f"every bundle needs {name} rows; see docs/bundle-format.md")]
    lo, hi = PLAUSIBLE_T_NS
    bad = np.flatnonzero((stream.t_ns < lo) | (stream.t_ns >= hi))
    if not bad.size:
        return []
    i = int(bad[0])
    return [Problem(
        f"{name}.time_out_of_range", f"{bad.size} of {len(stream)} rows have times outside "
        f"2000..2100 (first t={int(stream.t_ns[i])} ns)", file=stream.file,
        row=int(stream.line[i]),
        hint="t_ns counts nanoseconds since 1970-01-01 UTC; check the phone's clock, the unit "
             "(ns, not ms or s) and camera.clock_offset_ns")]


def _units(session: Session) -> list[Problem]:
    """Sensor values off by a unit factor: accelerometer in g, gyro in deg/s, magnetometer in
    gauss or nT, Android orientation angles beyond their ranges."""
    out: list[Problem] = []
    acc, gyro, mag = session.accel, session.gyro, session.mag
    if acc is not None and acc.with_gravity and len(acc) >= UNIT_MIN_ROWS:
        g = float(np.median(np.linalg.norm(acc.xyz, axis=1)))
        if not 0.5 * G_MPS2 <= g <= 2.0 * G_MPS2:
            in_g = 0.5 <= g <= 2.0
            out.append(_unit_problem(acc, f"median acceleration is {g:.3g}, gravity is "
                                     f"{G_MPS2} m/s^2" + (": the values look like g" if in_g
                                                          else ""),
                                     "write m/s^2 including gravity (g x 9.80665)"))
    if gyro is not None and len(gyro) >= UNIT_MIN_ROWS:
        w = float(np.percentile(np.linalg.norm(gyro.xyz, axis=1), 95))
        if w > 10.0:
            out.append(_unit_problem(gyro, f"95% of angular rates reach {w:.3g} rad/s, more "
                                     "than a phone in a car turns: the values look like deg/s",
                                     "write rad/s (deg/s / 57.2958)"))
    if mag is not None and len(mag) >= UNIT_MIN_ROWS:
        b = float(np.median(np.linalg.norm(mag.xyz, axis=1)))
        if not 1.0 <= b <= 5000.0:
            out.append(_unit_problem(mag, f"median field is {b:.3g}; the Earth's is 25..65 uT "
                                     "(gauss or nT?)", "write microtesla (gauss x 100)"))
    att = session.attitude
    if att is not None and att.convention == "android_orientation_deg" and len(att):
        out += _angle_ranges(att)
    return out


def _unit_problem(stream: Vector3Stream, message: str, hint: str) -> Problem:
    return Problem(f"{stream.name}.wrong_unit", message, file=stream.file, hint=hint)


def _angle_ranges(att: AttitudeTrack) -> list[Problem]:
    out: list[Problem] = []
    for k, (name, limit) in enumerate((("azimuth", 360.0), ("pitch", 180.0), ("roll", 180.0))):
        over = np.flatnonzero(np.abs(att.values[:, k]) > limit)
        if over.size:
            i = int(over[0])
            out.append(Problem(
                "orientation.out_of_range", f"{over.size} {name} angles exceed +-{limit:g} "
                f"degrees (first {att.values[i, k]:g})", file=att.file, row=int(att.line[i]),
                hint="android_orientation_deg takes degrees: azimuth 0..360, pitch and roll "
                     "within +-180"))
    return out


def _mount(manifest: dict[str, object]) -> list[Problem]:
    camera = manifest.get("camera")
    if not isinstance(camera, dict) or camera.get("mount") != "matrix":
        return []
    m = camera.get("body_from_camera")
    if m is None:
        return [Problem("manifest.bad_mount", "mount 'matrix' needs camera.body_from_camera",
                        file="manifest.json", hint="give the 3x3 rotation camera -> body")]
    r = np.asarray(m, dtype=np.float64)
    if (r.shape != (3, 3) or not np.allclose(r @ r.T, np.eye(3), atol=1e-3)
            or np.linalg.det(r) < 0):
        return [Problem("manifest.bad_mount", "camera.body_from_camera is not a rotation "
                        "(orthonormal, determinant +1)", file="manifest.json",
                        hint="give the 3x3 rotation camera -> body")]
    return []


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


def _gnss(gnss: GnssTrack, frames: Frames | None, options: ReadOptions,
          native: bool = True) -> list[Problem]:
    out: list[Problem] = []
    for code, bad, what in (
            ("gnss.bad_accuracy", (gnss.h_acc_m < 0) & native, "h_acc_m is negative"),
            ("gnss.height_out_of_range", np.abs(gnss.height_m) > 10_000.0,
             "height_m is outside +-10 km")):
        idx = np.flatnonzero(bad)
        if idx.size:
            i = int(idx[0])
            out.append(Problem(code, f"{idx.size} fixes: {what} (first {gnss.h_acc_m[i]:g})"
                               if code == "gnss.bad_accuracy" else
                               f"{idx.size} fixes: {what} (first {gnss.height_m[i]:g})",
                               file=gnss.file, row=int(gnss.line[i]),
                               severity="error" if native else "warning",
                               hint="accuracies are 1-sigma metres; heights are ellipsoidal "
                                    "metres"))
    for code, values, limit in (("gnss.lat_out_of_range", gnss.lat_deg, 90.0),
                                ("gnss.lon_out_of_range", gnss.lon_deg, 180.0)):
        for i in np.flatnonzero(np.abs(values) > limit)[:20]:
            out.append(Problem(code, f"{values[i]} is outside [-{limit:g}, {limit:g}] degrees",
                               file=gnss.file, row=int(gnss.line[i]),
                               hint="write WGS84 latitude and longitude in decimal degrees"))
    out += _degrees_and_count(gnss, gnss.preferred(options.gnss_provider_preference))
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


def _degrees_and_count(gnss: GnssTrack, track: GnssTrack) -> list[Problem]:
    """Coordinates that are numbers in range but not degrees (every fix within +-pi/2 and
    +-pi: radians; in degrees that is open sea off Africa, no road), and a track of a single
    fix per provider (nothing can place frames over time): errors."""
    out: list[Problem] = []
    lat, lon = gnss.lat_deg[np.isfinite(gnss.lat_deg)], gnss.lon_deg[np.isfinite(gnss.lon_deg)]
    if lat.size and bool(np.all(np.abs(lat) <= np.pi / 2) and np.all(np.abs(lon) <= np.pi)):
        out.append(Problem(
            "gnss.not_degrees", f"every fix lies within +-{np.pi / 2:.4f} latitude and "
            f"+-{np.pi:.4f} longitude (first {lat[0]:.6f}, {lon[0]:.6f}): radians, not degrees",
            file=gnss.file, hint="write WGS84 latitude and longitude in decimal degrees "
            "(multiply radians by 180/pi)"))
    if len(gnss) and not len(track):  # no provider has two fixes
        counts = ", ".join(f"{n} {p}" for p, n in gnss.providers().items())
        out.append(Problem(
            "gnss.too_few_fixes", f"no provider has two fixes ({counts}): a single fix "
            "cannot place frames along a drive", file=gnss.file, row=int(gnss.line[0]),
            hint="keep GNSS on while recording: a track needs fixes all along it"))
    return out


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
