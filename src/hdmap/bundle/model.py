"""The in-memory :class:`Session` every reader produces.

All times are ``t_ns``: integer nanoseconds since the Unix epoch (UTC), the one time base of
bundle format v1. Arrays are numpy, one row per sample, in file order.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np
from numpy.typing import NDArray

from hdmap.errors import Problem

if TYPE_CHECKING:
    from hdmap.bundle.fs import BundleFS

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

#: How an :class:`AttitudeTrack`'s ``values`` are to be read (see docs/conventions.md).
AttitudeConvention = Literal[
    "quat_ned_from_body",  # values (N, 4) w, x, y, z: rotates body vectors into NED
    "quat_enu_from_body",  # values (N, 4) w, x, y, z: Android rotation vector (world ENU)
    "quat_nwu_from_body",  # values (N, 4) w, x, y, z: iOS CMAttitude x-north-z-vertical
    "android_orientation_deg",  # values (N, 3) azimuth, pitch, roll in degrees (getOrientation)
]


@dataclass(slots=True)
class Stream:
    """Rows of one stream: where they came from and how many were skipped as damaged."""

    name: str
    file: str
    t_ns: I64
    line: I64  # 1-based line number of each row in ``file`` (for error messages)
    skipped: int = 0
    damaged_values: int = 0  # optional values of kept rows that were damaged, read as NaN

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])


@dataclass(slots=True)
class GnssTrack(Stream):
    """GNSS fixes. Heights are ellipsoidal (WGS84), accuracies 1-sigma metres; NaN = absent."""

    lat_deg: F64 = field(default_factory=lambda: np.empty(0))
    lon_deg: F64 = field(default_factory=lambda: np.empty(0))
    height_m: F64 = field(default_factory=lambda: np.empty(0))
    h_acc_m: F64 = field(default_factory=lambda: np.empty(0))
    v_acc_m: F64 = field(default_factory=lambda: np.empty(0))
    speed_mps: F64 = field(default_factory=lambda: np.empty(0))
    bearing_deg: F64 = field(default_factory=lambda: np.empty(0))
    provider: NDArray[np.str_] = field(default_factory=lambda: np.empty(0, dtype="<U8"))

    def providers(self) -> dict[str, int]:
        names, counts = np.unique(self.provider, return_counts=True)
        return {str(n): int(c) for n, c in zip(names, counts, strict=True)}

    def select(self, mask: NDArray[np.bool_]) -> GnssTrack:
        return GnssTrack(
            name=self.name, file=self.file, t_ns=self.t_ns[mask], line=self.line[mask],
            skipped=self.skipped, damaged_values=self.damaged_values,
            lat_deg=self.lat_deg[mask], lon_deg=self.lon_deg[mask],
            height_m=self.height_m[mask], h_acc_m=self.h_acc_m[mask],
            v_acc_m=self.v_acc_m[mask], speed_mps=self.speed_mps[mask],
            bearing_deg=self.bearing_deg[mask], provider=self.provider[mask],
        )

    def preferred(self, preference: tuple[str, ...]) -> GnssTrack:
        """The rows of the first provider in ``preference`` that has at least two fixes.

        Providers not named in ``preference`` come after it, alphabetically.
        """
        present = self.providers()
        order = [p for p in preference if p in present] + sorted(set(present) - set(preference))
        for name in order:
            if present[name] >= 2:
                return self.select(self.provider == name)
        return self.select(np.zeros(len(self), dtype=bool))


@dataclass(slots=True)
class AttitudeTrack(Stream):
    """Device attitude samples in the reader's own convention; ``hdmap.geo.frames`` maps them
    to ``ned_from_body``. ``heading_reference`` says whether yaw is from magnetic or true north.
    """

    values: F64 = field(default_factory=lambda: np.empty((0, 4)))
    convention: AttitudeConvention = "quat_ned_from_body"
    heading_reference: Literal["magnetic", "true"] = "true"


@dataclass(slots=True)
class Vector3Stream(Stream):
    """A 3-axis sensor in the device (body) frame: accel m/s^2, gyro rad/s, mag microtesla."""

    xyz: F64 = field(default_factory=lambda: np.empty((0, 3)))
    unit: str = ""
    with_gravity: bool = True  # accelerometers: False for linear (gravity removed) acceleration


@dataclass(slots=True)
class TableStream(Stream):
    """Optional streams (OBD2 speed, cell network): named float columns."""

    columns: dict[str, F64] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """Pinhole camera intrinsics in pixels, image origin top-left, u right, v down."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion_model: Literal["none", "radtan", "fisheye"] = "none"
    distortion: tuple[float, ...] = ()

    @property
    def K(self) -> F64:  # noqa: N802 - the conventional name of the intrinsics matrix
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(slots=True)
class Frames(Stream):
    """Camera frames: either image files (``files``) or a video (``video`` + ``frame_index``).

    ``t_ns`` is already corrected by the manifest's camera clock offset.
    """

    files: list[str] | None = None
    video: str | None = None
    frame_index: I64 | None = None
    fs: BundleFS | None = None

    def image(self, i: int) -> NDArray[np.uint8]:
        """Decode frame ``i`` as a BGR uint8 array (OpenCV's order)."""
        from hdmap.bundle.images import decode_frame

        return decode_frame(self, i)


@dataclass(slots=True)
class Session:
    """One recording, whatever its source, in one time base (``t_ns``, Unix epoch UTC)."""

    source: str  # "native", "gnsslogger" or "sensorlogger"
    path: str
    manifest: dict[str, object] = field(default_factory=dict)
    intrinsics: Intrinsics | None = None
    frames: Frames | None = None
    gnss: GnssTrack | None = None
    attitude: AttitudeTrack | None = None
    accel: Vector3Stream | None = None
    gyro: Vector3Stream | None = None
    mag: Vector3Stream | None = None
    extra: dict[str, Stream] = field(default_factory=dict)
    problems: list[Problem] = field(default_factory=list)

    @property
    def session_id(self) -> str:
        return str(self.manifest.get("session_id", ""))

    def streams(self) -> dict[str, Stream]:
        """Every stream present, by name (``gnss``, ``orientation``, ``accel``, ...)."""
        named: dict[str, Stream | None] = {
            "gnss": self.gnss, "orientation": self.attitude, "accel": self.accel,
            "gyro": self.gyro, "mag": self.mag, "frames": self.frames,
        }
        out = {k: v for k, v in named.items() if v is not None}
        out.update(self.extra)
        return out

    @property
    def errors(self) -> list[Problem]:
        return [p for p in self.problems if p.severity == "error"]
