"""A CAMM MP4 (Google's Camera Motion Metadata: a ``meta`` track with the ``camm`` sample
entry) -> :class:`Recording`.

Each sample is one packet, little-endian: ``uint16 reserved, uint16 type``, then by type
0 ``float angle_axis[3]``, 1 ``int32 pixel_exposure_time, rolling_shutter_skew_time``,
2 ``float gyro[3]`` (rad/s), 3 ``float acceleration[3]`` (m/s^2), 4 ``float position[3]``,
5 ``double latitude, longitude, altitude``, 6 ``double time_gps_epoch; int32 gps_fix_type;
double latitude, longitude; float altitude, horizontal_accuracy, vertical_accuracy,
velocity_east, velocity_north, velocity_up, speed_accuracy``, 7 ``float magnetic_field[3]``.
A packet is timed by its sample's media time. ``time_gps_epoch`` is, by the spec, seconds
since the GPS epoch (1980-01-06, GPS time: UTC + leap seconds); some writers put Unix seconds
(mapillary_tools) or milliseconds there, so the reading closest to the MP4's creation time
(else the first plausible one) is taken, and said (:func:`_epoch_reading`). Type 5 has no
time: the media clock is then put on UTC by the MP4's creation time (``mvhd``).
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable
from datetime import UTC, datetime

import numpy as np

from hdmap.bundle.importers.camera import from_fov
from hdmap.bundle.importers.mp4 import Movie, Track, movie_model, mp4_error, read_samples
from hdmap.bundle.importers.mp4_recording import Fixes, Samples, Telemetry, to_recording
from hdmap.bundle.importers.recording import Assumption, Recording

#: packet type -> (little-endian layout after the 4-byte header, name)
PACKETS = {0: ("<3f", "angle_axis"), 1: ("<2i", "exposure"), 2: ("<3f", "gyro"),
           3: ("<3f", "acceleration"), 4: ("<3f", "position"), 5: ("<3d", "min_gps"),
           6: ("<didd7f", "gps"), 7: ("<3f", "magnetic_field")}
GPS_EPOCH_UNIX_S = int(datetime(1980, 1, 6, tzinfo=UTC).timestamp())
#: (first Unix second, GPS - UTC in seconds) since 1999 (IERS Bulletin C)
LEAP_SECONDS = [(int(datetime(y, m, 1, tzinfo=UTC).timestamp()), n) for y, m, n in (
    (1999, 1, 13), (2006, 1, 14), (2009, 1, 15), (2012, 7, 16), (2015, 7, 17), (2017, 1, 18))]


def gps_to_unix_s(t_gps: float) -> float:
    """Seconds since the GPS epoch (GPS time) -> Unix seconds (UTC)."""
    t = GPS_EPOCH_UNIX_S + t_gps
    leap = next((n for start, n in reversed(LEAP_SECONDS) if t - n >= start), 13)
    return t - leap


def parse_packet(data: bytes) -> tuple[int, tuple[float, ...]] | None:
    """``(type, values)`` of one CAMM sample; None for a type this reader does not know."""
    if len(data) < 4:
        raise ValueError(f"{len(data)} bytes, shorter than the 4-byte header")
    kind = struct.unpack_from("<H", data, 2)[0]
    if kind not in PACKETS:
        return None
    layout = PACKETS[kind][0]
    if len(data) < 4 + struct.calcsize(layout):
        raise ValueError(f"type {kind} needs {4 + struct.calcsize(layout)} bytes, has "
                         f"{len(data)}")
    return kind, struct.unpack_from(layout, data, 4)


def read_packets(movie: Movie, track: Track) -> dict[int, tuple[list[int], list[tuple]]]:
    """Media time (ns) and values of every packet, by type."""
    t_ns = track.start_ns()
    out: dict[int, tuple[list[int], list[tuple]]] = {}
    for i, data in read_samples(movie, track):
        try:
            got = parse_packet(data)
        except ValueError as exc:
            raise mp4_error("bad_telemetry", f"CAMM sample {i} cannot be read: {exc}",
                            movie.path, "the telemetry track is damaged; copy the file from "
                            "the camera again") from exc
        if got is not None:
            times, values = out.setdefault(got[0], ([], []))
            times.append(int(t_ns[i]))
            values.append(got[1])
    return out


#: readings of ``time_gps_epoch``, in the order preferred when the MP4 has no creation time
READINGS: list[tuple[str, Callable[[float], float]]] = [
    ("GPS seconds (the spec), leap seconds removed", gps_to_unix_s),
    ("Unix seconds (as mapillary_tools writes it)", lambda v: v),
    ("Unix milliseconds", lambda v: v / 1000.0),
    ("GPS milliseconds, leap seconds removed", lambda v: gps_to_unix_s(v / 1000.0)),
]
Y2000_UNIX_S = 946_684_800


def _epoch_reading(v: np.ndarray, movie: Movie) -> tuple[Callable[[float], float], str]:
    """How to read ``time_gps_epoch``: the reading closest to the MP4's creation time, else
    the first (in :data:`READINGS` order) that falls between 2000 and tomorrow."""
    sample = float(np.median(v[v > 0])) if (v > 0).any() else 0.0
    created = movie.creation_unix_s
    if created is not None and created > Y2000_UNIX_S:
        name, read = min(READINGS, key=lambda r: abs(r[1](sample) - created))
        return read, f"time_gps_epoch read as {name}: the reading closest to the MP4 creation time"
    for name, read in READINGS:
        if Y2000_UNIX_S <= read(sample) <= time.time() + 86_400:
            return read, f"time_gps_epoch read as {name}"
    return gps_to_unix_s, "time_gps_epoch read as GPS seconds (the spec); no reading is plausible"


def fixes(movie: Movie, packets: dict[int, tuple[list[int], list[tuple]]],
          assumed: list[Assumption]) -> Fixes:
    if 6 in packets:
        t, rows = packets[6]
        a = np.array(rows, dtype=np.float64)
        read, how = _epoch_reading(a[:, 0], movie)
        assumed.append(Assumption("clock_offset_estimated", how))
        utc = np.array([round(read(s) * 1e9) if s > 0 else -1 for s in a[:, 0]], np.int64)
        ve, vn = a[:, 7], a[:, 8]
        return Fixes(media_ns=np.array(t, np.int64), lat_deg=a[:, 2], lon_deg=a[:, 3],
                     alt_m=a[:, 4], speed_mps=np.hypot(ve, vn), fixed=a[:, 1] >= 2,
                     utc_ns=utc, h_acc_m=a[:, 5], dop=np.full(len(a), np.nan),
                     provider="CAMM gps")
    if 5 in packets:
        t, rows = packets[5]
        a = np.array(rows, dtype=np.float64)
        media = np.array(t, np.int64)
        if movie.creation_unix_s is None:
            raise mp4_error("no_gps_time", "CAMM type 5 positions carry no time and the MP4 "
                            "has no creation time", movie.path,
                            "record with type 6 GPS packets (time_gps_epoch)")
        utc = np.full(len(a), -1, np.int64)
        utc[0] = movie.creation_unix_s * 10**9 + int(media[0])
        assumed.append(Assumption("clock_offset_estimated", "CAMM type 5 has no time: media "
                                  "clock from the MP4 creation time (1 s resolution, may be "
                                  "the camera's local time)"))
        return Fixes(media_ns=media, lat_deg=a[:, 0], lon_deg=a[:, 1], alt_m=a[:, 2],
                     speed_mps=np.full(len(a), np.nan), fixed=np.ones(len(a), bool),
                     utc_ns=utc, provider="CAMM min_gps")
    empty = np.empty(0)
    return Fixes(media_ns=np.empty(0, np.int64), lat_deg=empty, lon_deg=empty, alt_m=empty,
                 speed_mps=empty, fixed=np.empty(0, bool), utc_ns=np.empty(0, np.int64))


def _samples(packets: dict[int, tuple[list[int], list[tuple]]], kind: int) -> Samples | None:
    if kind not in packets:
        return None
    t, rows = packets[kind]
    return Samples(np.array(t, np.int64), np.array(rows, dtype=np.float64))


def import_camm(movie: Movie, fov_deg: float | None = None) -> Recording:
    track = movie.track("camm")
    if track is None:
        raise mp4_error("no_telemetry", "the file has no CAMM track", movie.path,
                        "pass a video recorded with camera motion metadata")
    packets = read_packets(movie, track)
    assumed: list[Assumption] = []
    f = fixes(movie, packets, assumed)
    accel, gyro = _samples(packets, 3), _samples(packets, 2)
    if accel is not None or gyro is not None:
        assumed.append(Assumption("imu_axes_assumed", "CAMM's 'XYZ axes of the camera' "
                                  "taken as x right, y down, z forward"))
    video = movie.video()
    if fov_deg is None:
        raise mp4_error("no_intrinsics", "CAMM records no lens or focal length", movie.path,
                        "give the camera's horizontal field of view with --fov-deg")
    width, height = (video.width, video.height) if video is not None else (0, 0)
    k, why = from_fov(width, height, fov_deg)
    tel = Telemetry(source="camm", model=movie_model(movie, "CAMM camera"), fixes=f,
                    accel=accel, gyro=gyro, assumed=assumed)
    return to_recording(movie, tel, k, why)

