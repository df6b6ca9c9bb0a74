"""A GoPro MP4's GPMF track (sample entry ``gpmd``) -> :class:`GoproTelemetry`, on the media
clock of the MP4 (ns from the start of the track).

The samples of one stream in one payload are spread evenly over the payload's duration (as
gpmf-parser's and mapillary_tools' readers do). GPS5 gives latitude, longitude, altitude, 2D
and 3D speed with one ``GPSU`` (UTC, ``yymmddhhmmss.sss``), ``GPSF`` (fix) and ``GPSP`` (DOP x
100) per payload; GPS9 gives time (days since 2000 and seconds since midnight), DOP and fix
with each fix. ACCL and GYRO are put into the camera frame (x right, y down, z forward) by
``ORIN`` (the channel order in GoPro's axes; lower case negated) or, for cameras that write
none, the channel order gpmf-parser's README gives for the model. GoPro's axes (the README's
"IMU Orientation" figure): X to the camera's left, Y out of the back, Z up.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import UTC, datetime

import numpy as np

from hdmap.bundle.importers.gpmf import GpmfError, Klv, Stream, find_text, numbers, streams, text
from hdmap.bundle.importers.mp4 import Movie, Track, mp4_error, read_samples
from hdmap.bundle.importers.mp4_recording import Samples
from hdmap.bundle.model import F64, I64

EPOCH_2000_NS = int(datetime(2000, 1, 1, tzinfo=UTC).timestamp()) * 10**9
#: ACCL/GYRO channel order of cameras that write no ORIN (gpmf-parser README, by DVNM)
ORIN_BY_MODEL = {"camera": "ZXY", "hero5 black": "ZXY", "hero6 black": "YxZ",
                 "hero7 black": "YxZ", "fusion": "yXZ"}
DEFAULT_ORIN = "ZXY"
#: GoPro axis -> (camera axis, sign): camera x = -X, y = -Z, z = -Y
GOPRO_TO_CAMERA = {"X": (0, -1.0), "Z": (1, -1.0), "Y": (2, -1.0)}


@dataclass(slots=True)
class GpsFixes:
    media_ns: I64
    lat_deg: F64
    lon_deg: F64
    alt_m: F64
    speed_mps: F64  # 2D ground speed
    fix: I64  # 0 none, 2 2D, 3 3D
    dop: F64  # NaN where unknown
    utc_ns: I64  # the receiver's UTC time of the fix, -1 where the source gives none
    above_msl: bool = False  # GPSA 'MSLV'
    kind: str = "GPS5"


@dataclass(slots=True)
class GoproTelemetry:
    model: str
    lens: str | None  # VFOV: W, S, L, H, ...
    gps: GpsFixes
    accel: Samples  # m/s^2, camera frame
    gyro: Samples  # rad/s, camera frame
    grav: Samples | None = None  # GRAV as written (unit vector), camera's axes
    cori: Samples | None = None  # CORI quaternions (w, x, y, z), relative to the first
    payloads: int = 0
    orin: dict[str, str] = field(default_factory=dict)


def gpsu_ns(value: str) -> int:
    """``yymmddhhmmss.sss`` (UTC, 20yy) -> Unix ns."""
    dt = datetime.strptime(value[:16], "%y%m%d%H%M%S.%f").replace(tzinfo=UTC)
    return int(dt.timestamp()) * 10**9 + dt.microsecond * 1000


def to_camera(values: F64, orin: str) -> F64:
    """Channels in ``orin`` order (GoPro axes, lower case negated) -> camera x, y, z."""
    out = np.zeros((len(values), 3))
    for ch, letter in enumerate(orin[:3]):
        axis, sign = GOPRO_TO_CAMERA[letter.upper()]
        out[:, axis] = values[:, ch] * sign * (-1.0 if letter.islower() else 1.0)
    return out


def _orin(stream: Stream, model: str) -> str:
    klv = stream.props.get("ORIN")
    if klv is not None:
        got = klv.data[:3].decode("latin-1")
        if len(got) == 3 and sorted(got.upper()) == ["X", "Y", "Z"]:
            return got
    return ORIN_BY_MODEL.get(model.lower(), DEFAULT_ORIN)


def _first(klv: Klv | None) -> float | None:
    return None if klv is None else float(numbers(klv).reshape(-1)[0])


def _ints(parts: list[I64]) -> I64:
    return np.concatenate(parts).astype(np.int64) if parts else np.empty(0, np.int64)


def spread(t0: int, dur: int, n: int) -> I64:
    """Times of ``n`` samples spread evenly over a payload starting at ``t0``."""
    return t0 + (np.arange(n, dtype=np.int64) * dur) // max(n, 1)


class _Acc:
    """Collects one stream kind over all payloads."""

    def __init__(self) -> None:
        self.t: list[I64] = []
        self.v: list[F64] = []

    def add(self, t0: int, dur: int, values: F64) -> I64:
        t = spread(t0, dur, len(values))
        self.t.append(t)
        self.v.append(values)
        return t

    def samples(self, width: int) -> Samples:
        if not self.t:
            return Samples(np.empty(0, np.int64), np.empty((0, width)))
        return Samples(np.concatenate(self.t), np.concatenate(self.v))


def _gps_rows(s: Stream) -> tuple[F64, I64]:
    """(dop, utc_ns) per fix of one GPS5/GPS9 stream."""
    n = len(s.values)
    if s.key == "GPS9":
        days, secs = s.values[:, 5], s.values[:, 6]
        utc = EPOCH_2000_NS + (days * 86400 * 10**9).astype(np.int64) + np.round(
            secs * 1e9).astype(np.int64)
        return s.values[:, 7].copy(), utc
    utc = np.full(n, -1, dtype=np.int64)
    if "GPSU" in s.props and n:
        try:
            utc[0] = gpsu_ns(text(s.props["GPSU"]))
        except ValueError:
            utc[0] = -1
    gpsp = _first(s.props.get("GPSP"))
    dop = np.full(n, np.nan if gpsp is None or gpsp >= 9999 else gpsp / 100.0)
    return dop, utc


def read_gopro(movie: Movie, track: Track) -> GoproTelemetry:
    """Every payload of ``track`` (GPMF) -> :class:`GoproTelemetry`."""
    t0s, durs = track.start_ns(), track.duration_ns()
    gps_t: list[I64] = []
    gps_fix: list[I64] = []
    gps_utc: list[I64] = []
    gps_v: list[F64] = []
    gps_dop: list[F64] = []
    accel, gyro, grav, cori = _Acc(), _Acc(), _Acc(), _Acc()
    names: dict[str, str] = {}
    orins: dict[str, str] = {}
    above_msl, kind = False, ""
    for i, payload in read_samples(movie, track):
        try:
            found, dev_names = streams(payload)
        except GpmfError as exc:
            raise mp4_error("bad_telemetry", f"GPMF payload {i} cannot be read: {exc}",
                            movie.path, "the telemetry track is damaged; copy the file "
                            "from the camera again") from exc
        for k, v in dev_names.items():
            names.setdefault(k, v)
        model = names.get("DVNM", "")
        t0, dur = int(t0s[i]), int(durs[i])
        gps = [s for s in found if s.key == "GPS9"] or [s for s in found if s.key == "GPS5"]
        if gps and len(gps[0].values):
            s = gps[0]
            t = spread(t0, dur, len(s.values))
            dop, utc = _gps_rows(s)
            fix = (s.values[:, 8] if s.key == "GPS9" else
                   np.full(len(t), _first(s.props.get("GPSF")) or 0.0)).astype(np.int64)
            gps_t.append(t)
            gps_v.append(s.values[:, :4])
            gps_fix.append(fix)
            gps_dop.append(dop)
            gps_utc.append(utc)
            kind = s.key
            gpsa = s.props.get("GPSA")
            above_msl = above_msl or (gpsa is not None and gpsa.data[:4] == b"MSLV")
        for s in found:
            if s.key in ("ACCL", "GYRO") and s.values.shape[1] >= 3:
                orins[s.key] = _orin(s, model)
                (accel if s.key == "ACCL" else gyro).add(
                    t0, dur, to_camera(s.values[:, :3], orins[s.key]))
            elif s.key == "GRAV" and s.values.shape[1] >= 3:
                grav.add(t0, dur, s.values[:, :3])
            elif s.key == "CORI" and s.values.shape[1] >= 4:
                cori.add(t0, dur, s.values[:, :4])
    lens = names.get("VFOV") or find_text(movie.udta.get("GPMF", b""), "VFOV")
    pos = np.concatenate(gps_v) if gps_v else np.empty((0, 4))
    fixes = GpsFixes(media_ns=_ints(gps_t), lat_deg=pos[:, 0], lon_deg=pos[:, 1],
                     alt_m=pos[:, 2], speed_mps=pos[:, 3], fix=_ints(gps_fix),
                     dop=np.concatenate(gps_dop) if gps_dop else np.empty(0),
                     utc_ns=_ints(gps_utc), above_msl=above_msl, kind=kind or "none")
    g, c = grav.samples(3), cori.samples(4)
    return GoproTelemetry(model=names.get("DVNM", ""), lens=lens or None, gps=fixes,
                          accel=accel.samples(3), gyro=gyro.samples(3),
                          grav=g if len(g.media_ns) else None,
                          cori=c if len(c.media_ns) else None, payloads=len(track),
                          orin=orins)
