"""What an importer reads from a source before it becomes a bundle: :class:`Recording`.

Every importer (photos, GoPro, CAMM, video + track) fills one; :mod:`.emit` writes it as a
native bundle v1. Times are ``t_ns`` (Unix epoch UTC), angles degrees (``_deg``), heights
metres. What the source did not give and the importer assumed is an :class:`Assumption`
(written to the manifest's ``import.assumed`` and reported by ``hdmap validate`` as an
``import.<code>`` warning, see :mod:`hdmap.bundle.imported`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hdmap.bundle.model import F64, I64, Intrinsics

UERE_M = 5.0  # user equivalent range error: h_acc_m = DOP x UERE
DEFAULT_H_ACC_M = 10.0


@dataclass(frozen=True, slots=True)
class Assumption:
    """One thing the source lacked and the importer estimated: a stable ``code`` (one of
    :data:`hdmap.bundle.imported.ASSUMPTIONS`) and what exactly was assumed."""

    code: str
    detail: str


def horizontal_accuracy(h_acc_m: F64, dop: F64, what: str,
                        assumed: list[Assumption]) -> F64:
    """``h_acc_m`` where given (finite, > 0), else DOP x :data:`UERE_M`, else
    :data:`DEFAULT_H_ACC_M`; each estimate is appended to ``assumed`` (counting ``what``)."""
    h_acc = np.where(np.isfinite(h_acc_m) & (h_acc_m > 0), h_acc_m, np.nan)
    from_dop = ~np.isfinite(h_acc) & np.isfinite(dop) & (dop > 0)
    h_acc[from_dop] = dop[from_dop] * UERE_M
    if from_dop.any():
        assumed.append(Assumption("accuracy_from_dop", f"{int(from_dop.sum())} {what}"))
    missing = ~np.isfinite(h_acc)
    if missing.any():
        h_acc[missing] = DEFAULT_H_ACC_M
        assumed.append(Assumption("accuracy_default", f"{int(missing.sum())} {what}: "
                                  f"{DEFAULT_H_ACC_M:g} m"))
    return np.asarray(h_acc, dtype=np.float64)


@dataclass(slots=True)
class Track:
    """GNSS fixes, one row each; NaN where the source gives no value."""

    t_ns: I64
    lat_deg: F64
    lon_deg: F64
    height_m: F64
    h_acc_m: F64
    speed_mps: F64
    bearing_deg: F64
    provider: str

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])


@dataclass(slots=True)
class ImageFrames:
    """Still images (photos): one file per frame, in time order."""

    t_ns: I64
    files: list[Path]


@dataclass(slots=True)
class VideoFrames:
    """A video referenced as it is: frame ``frame_index[i]`` (``i`` where None) of ``video``
    was captured at ``t_ns[i]``."""

    t_ns: I64
    video: Path
    frame_index: I64 | None = None


@dataclass(slots=True)
class Recording:
    """Everything one source gives, in bundle units, plus what was assumed."""

    source: str  # "photos", "gopro", "camm", "video_track", "blackvue"
    device_model: str
    track: Track
    frames: ImageFrames | VideoFrames
    intrinsics: Intrinsics
    #: camera heading per attitude sample (true north, clockwise), pitch and roll level
    attitude_t_ns: I64 = field(default_factory=lambda: np.empty(0, np.int64))
    heading_deg: F64 = field(default_factory=lambda: np.empty(0))
    heading_reference: str = "true"
    accel_t_ns: I64 | None = None
    accel_mps2: F64 | None = None  # (N, 3) in the camera frame (x right, y down, z forward)
    gyro_t_ns: I64 | None = None
    gyro_radps: F64 | None = None
    clock_offset_ns: int = 0
    assumed: list[Assumption] = field(default_factory=list)
    sources: list[str] = field(default_factory=list)  # the input files, for the manifest
