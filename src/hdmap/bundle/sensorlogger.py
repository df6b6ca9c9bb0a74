"""Reader for Sensor Logger exports (tszheichoi's app, Android and iOS).

Units as the app documents them (awesome-sensor-logger, UNITS.md and COORDINATES.md):

* ``time``: nanoseconds since the Unix epoch; ``seconds_elapsed``: seconds since start.
* ``Location.csv``: latitude/longitude degrees, ``altitude`` metres above the WGS84 ellipsoid,
  ``horizontalAccuracy``/``verticalAccuracy`` metres (about 1 sigma), ``speed`` m/s, ``bearing``
  degrees from north; a negative value means invalid (read as NaN).
* ``Orientation.csv``: ``qz,qy,qx,qw`` (dimensionless) and ``roll,pitch,yaw`` in radians. On
  Android the quaternion is the rotation vector (device -> world ENU, magnetic north); on iOS it
  is CMAttitude in the x-north-z-vertical frame (true north). ``Metadata.csv`` says which.
* ``Accelerometer.csv``/``TotalAcceleration.csv`` m/s^2, ``Gyroscope.csv`` rad/s,
  ``Magnetometer.csv`` microtesla, axes of the device.
* ``Camera/<epoch-ms>.jpg``: one frame per file, the name is Unix epoch **milliseconds**.
* ``<epoch-ms>.mp4`` (Camera in Video mode, VIDEO.md): the name is the first frame's time;
  frame k at the name + (its sample time - the first's). VIDEO_SYNCHRONIZATION.md says the
  name is the session's start instead, a few hundred ms before the first frame, and that a
  timed metadata track holds each frame's epoch ns; its box layout is not published (only
  exiftool's tag name), so it is not read: ``frames.video_time_from_name`` says so.
"""

from __future__ import annotations

import io

import numpy as np
import pandas as pd

from hdmap.bundle.csvtable import Table, read_table
from hdmap.bundle.fs import BundleFS
from hdmap.bundle.model import AttitudeTrack, Session, Vector3Stream
from hdmap.bundle.native import gnss_from_table
from hdmap.errors import BundleError, Problem

LOCATION = "Location.csv"
ORIENTATION = "Orientation.csv"
METADATA = "Metadata.csv"
VECTORS = {"accel": ("TotalAcceleration.csv", "Accelerometer.csv"),
           "gyro": ("Gyroscope.csv",), "mag": ("Magnetometer.csv",)}
UNITS = {"accel": "m/s^2", "gyro": "rad/s", "mag": "uT"}
KNOWN_FILES = frozenset([LOCATION, ORIENTATION, METADATA, *(f for fs in VECTORS.values()
                                                            for f in fs)])
ANGLES_RAD = ("roll", "pitch", "yaw")
LOCATION_RENAME = {"latitude": "lat_deg", "longitude": "lon_deg", "altitude": "height_m",
                   "horizontalAccuracy": "h_acc_m", "verticalAccuracy": "v_acc_m",
                   "speed": "speed_mps", "bearing": "bearing_deg"}


def is_sensorlogger(fs: BundleFS, prefix: str = "") -> bool:
    return fs.exists(prefix + LOCATION) or fs.exists(prefix + METADATA)


def platform(fs: BundleFS, prefix: str, session: Session | None = None) -> str:
    """``android`` or ``ios`` from Metadata.csv (Android when the file does not say; a
    Metadata.csv that cannot be read is a problem in ``session``)."""
    if not fs.exists(prefix + METADATA):
        return "android"
    try:
        meta = pd.read_csv(io.BytesIO(fs.read_text(prefix + METADATA)), dtype=str)
    except BundleError as exc:
        if session is not None:
            session.problems.extend(exc.problems)
        return "android"
    except (pd.errors.ParserError, pd.errors.EmptyDataError, ValueError):
        return "android"
    col = next((c for c in meta.columns if c.strip().lower() == "platform"), None)
    if col is None or meta.empty:
        return "android"
    return "ios" if str(meta[col].iloc[0]).strip().lower() == "ios" else "android"


def parse(fs: BundleFS, prefix: str, session: Session) -> None:
    """Fill ``session`` from the Sensor Logger CSVs under ``prefix`` in ``fs``."""
    try:
        if fs.exists(prefix + LOCATION):
            raw = fs.read_text(prefix + LOCATION)
            t = read_table(_renamed(raw, LOCATION_RENAME), prefix + LOCATION,
                           ("lat_deg", "lon_deg"),
                           ("height_m", "h_acc_m", "v_acc_m", "speed_mps", "bearing_deg"),
                           time="time", strict=False, text_checked=True,
                           negative_is_missing=("h_acc_m", "v_acc_m", "speed_mps",
                                                "bearing_deg"))
            session.problems.extend(t.problems)
            session.gnss = gnss_from_table(t, prefix + LOCATION,
                                           provider=np.full(len(t), "sensorlogger", "<U12"))
    except BundleError as exc:
        session.problems.extend(exc.problems)
    try:
        if fs.exists(prefix + ORIENTATION):
            t = read_table(fs.read_text(prefix + ORIENTATION), prefix + ORIENTATION,
                           ("qw", "qx", "qy", "qz"), ANGLES_RAD, time="time", strict=False,
                           text_checked=True)
            session.problems.extend(t.problems)
            session.problems.extend(_angle_units(t, prefix + ORIENTATION))
            ios = platform(fs, prefix, session) == "ios"
            session.attitude = AttitudeTrack(
                name="orientation", file=prefix + ORIENTATION, t_ns=t.t_ns, line=t.line,
                skipped=t.skipped, damaged_values=t.damaged_values,
                values=np.column_stack([t.columns[c] for c in ("qw", "qx", "qy", "qz")]),
                convention="quat_nwu_from_body" if ios else "quat_enu_from_body",
                heading_reference="true" if ios else "magnetic")
    except BundleError as exc:
        session.problems.extend(exc.problems)
    for attr, names in VECTORS.items():
        name = next((prefix + n for n in names if fs.exists(prefix + n)), None)
        if name is None:
            continue
        try:
            t = read_table(fs.read_text(name), name, ("x", "y", "z"), time="time",
                           strict=False, text_checked=True)
        except BundleError as exc:
            session.problems.extend(exc.problems)
            continue
        session.problems.extend(t.problems)
        setattr(session, attr, Vector3Stream(
            name=attr, file=name, t_ns=t.t_ns, line=t.line, skipped=t.skipped,
            damaged_values=t.damaged_values, xyz=np.column_stack([t.columns[c] for c in "xyz"]),
            unit=UNITS[attr], with_gravity=not name.endswith(VECTORS["accel"][1])))


def _angle_units(t: Table, file: str) -> list[Problem]:
    """``orientation.wrong_unit`` when roll, pitch or yaw exceed 2 pi: degrees, not radians."""
    out: list[Problem] = []
    for name in ANGLES_RAD:
        values = t.columns[name]
        over = np.flatnonzero(np.isfinite(values) & (np.abs(values) > 2 * np.pi + 0.01))
        if over.size:
            i = int(over[0])
            out.append(Problem(
                "orientation.wrong_unit", f"{over.size} {name} values exceed 2 pi (first "
                f"{values[i]:g}): degrees where radians are expected", file=file,
                row=int(t.line[i]), hint="Sensor Logger writes roll, pitch and yaw in radians; "
                "convert degrees (divide by 57.2958)"))
    return out


def _renamed(data: bytes, mapping: dict[str, str]) -> bytes:
    """``data`` with its header row's column names renamed by ``mapping``."""
    head, sep, rest = data.partition(b"\n")
    cols = [mapping.get(c.strip(), c.strip())
            for c in head.decode("utf-8", errors="replace").split(",")]
    return ",".join(cols).encode() + sep + rest


def video_timing_warning(video: str) -> Problem:
    """What timing a Sensor Logger video's frames rests on (:func:`read_frames`)."""
    return Problem(
        "frames.video_time_from_name", "the video's frames are timed by its file name (Unix "
        "ms) plus their sample times; Sensor Logger's VIDEO.md says the name is the first "
        "frame's time (within 0.9 ms), its VIDEO_SYNCHRONIZATION.md that it is the session's "
        "start, up to about 0.7 s earlier on a slow phone; the per-frame timed metadata "
        "track is not read (its layout is not published)", file=video, severity="warning",
        hint="if the frames run ahead of the track, set camera.clock_offset_ns in "
             "manifest.json (e.g. 700000000)")
