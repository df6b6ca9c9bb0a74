"""A GoPro MP4 (GPMF telemetry track) -> :class:`Recording`.

Telemetry: :mod:`.gopro_telemetry`; the join with the video: :mod:`.mp4_recording`.
Intrinsics come from the lens mode the camera wrote (``VFOV`` in the telemetry or in
``moov/udta/GPMF``) and the table of known modes (:data:`.camera.CAMERA_MODES`), or from
``--fov-deg``. A camera that writes no ``VFOV`` (HERO5, HERO6) is assumed to be in Wide, its
default.
"""

from __future__ import annotations

import numpy as np

from hdmap.bundle.importers.camera import from_fov, from_mode
from hdmap.bundle.importers.gopro_telemetry import GoproTelemetry, read_gopro
from hdmap.bundle.importers.mp4 import Movie, mp4_error
from hdmap.bundle.importers.mp4_recording import Fixes, Telemetry, to_recording
from hdmap.bundle.importers.recording import Assumption, Recording
from hdmap.bundle.model import Intrinsics

#: VFOV letter -> :data:`.camera.CAMERA_MODES` key
LENS_MODES = {"W": "gopro_wide", "S": "gopro_superview", "L": "gopro_linear"}
LENS_NAMES = {"W": "Wide", "S": "SuperView", "L": "Linear", "H": "HyperView", "N": "Narrow",
              "M": "Medium", "X": "Max SuperView"}


def intrinsics_for(tel: GoproTelemetry, width: int, height: int, fov_deg: float | None,
                   movie: Movie) -> tuple[Intrinsics, Assumption]:
    if fov_deg is not None:
        return from_fov(width, height, fov_deg)
    lens = (tel.lens or "W")[:1].upper()
    if lens not in LENS_MODES:
        raise mp4_error("no_intrinsics", f"lens mode {LENS_NAMES.get(lens, lens)!s} (VFOV "
                        f"{tel.lens!r}) is not in the table of known camera modes", movie.path,
                        "give the camera's horizontal field of view with --fov-deg")
    k, why = from_mode(width, height, LENS_MODES[lens])
    if tel.lens is None:
        why = Assumption(why.code, f"{why.detail}; the camera wrote no lens mode (VFOV): "
                         "assumed Wide, its default")
    return k, why


def telemetry(tel: GoproTelemetry) -> Telemetry:
    g = tel.gps
    fixes = Fixes(media_ns=g.media_ns, lat_deg=g.lat_deg, lon_deg=g.lon_deg, alt_m=g.alt_m,
                  speed_mps=g.speed_mps, fixed=g.fix >= 2, utc_ns=g.utc_ns,
                  h_acc_m=np.full(len(g.media_ns), np.nan), dop=g.dop, above_msl=g.above_msl,
                  provider=f"GoPro {g.kind}")
    model = tel.model if tel.model.lower() not in ("", "camera") else "GoPro"
    return Telemetry(source="gopro", model=model, fixes=fixes, accel=tel.accel, gyro=tel.gyro)


def import_gopro(movie: Movie, fov_deg: float | None = None) -> Recording:
    track = movie.track("gpmd")
    if track is None:
        raise mp4_error("no_telemetry", "the file has no GoPro telemetry track (gpmd)",
                        movie.path, "record with GPS on, on a GoPro HERO5 or later")
    tel = read_gopro(movie, track)
    video = movie.video()
    width, height = (video.width, video.height) if video is not None else (0, 0)
    k, why = intrinsics_for(tel, width, height, fov_deg, movie)
    return to_recording(movie, telemetry(tel), k, why)
