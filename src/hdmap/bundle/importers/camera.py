"""Intrinsics for cameras that carry no calibration: from EXIF, a table of known camera
modes, or a field of view the user gives. Each returns the :class:`Assumption` it made.

The 35 mm equivalent focal length is defined on the diagonal (CIPA DC-008, as exiftool's
``ScaleFactor35efl``): ``f_px = f35 * diagonal_px / 43.267`` (the 36 x 24 mm diagonal).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hdmap.bundle.importers.recording import Assumption
from hdmap.bundle.model import Intrinsics

FULL_FRAME_DIAGONAL_MM = math.hypot(36.0, 24.0)


@dataclass(frozen=True, slots=True)
class CameraMode:
    """A lens mode of a known camera: its nominal horizontal field of view and lens model.
    ``fisheye`` here is the ideal equidistant lens (r = f theta, OpenCV fisheye with k1..k4
    zero), ``none`` a rectified (pinhole) image."""

    hfov_deg: float
    distortion_model: str


#: GoPro video lens modes at 16:9, nominal horizontal fields of view as GoPro's field-of-view
#: tables give them (HERO8..HERO12); Linear is rectified in the camera. Not a calibration.
CAMERA_MODES: dict[str, CameraMode] = {
    "gopro_wide": CameraMode(118.2, "fisheye"),
    "gopro_superview": CameraMode(122.6, "fisheye"),
    "gopro_linear": CameraMode(85.8, "none"),
}


def centred(width: int, height: int, f_px: float, model: str = "none",
            coefficients: tuple[float, ...] = ()) -> Intrinsics:
    return Intrinsics(width=width, height=height, fx=f_px, fy=f_px, cx=width / 2.0,
                      cy=height / 2.0, distortion_model=model,  # type: ignore[arg-type]
                      distortion=coefficients)


def from_fov(width: int, height: int, hfov_deg: float) -> tuple[Intrinsics, Assumption]:
    f_px = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    return centred(width, height, f_px), Assumption(
        "intrinsics_from_fov", f"horizontal field of view {hfov_deg:g} deg")


def from_mode(width: int, height: int, mode: str) -> tuple[Intrinsics, Assumption]:
    m = CAMERA_MODES[mode]
    half = math.radians(m.hfov_deg) / 2.0
    coefficients: tuple[float, ...]
    if m.distortion_model == "fisheye":  # equidistant: the image edge at theta = hfov / 2
        f_px, coefficients = (width / 2.0) / half, (0.0, 0.0, 0.0, 0.0)
    else:
        f_px, coefficients = (width / 2.0) / math.tan(half), ()
    return centred(width, height, f_px, m.distortion_model, coefficients), Assumption(
        "intrinsics_from_camera_mode", f"{mode}: horizontal field of view {m.hfov_deg:g} deg, "
        f"{m.distortion_model} distortion")


def from_exif(width: int, height: int, focal_mm: float | None, focal_35mm: float | None,
              plane_px_per_mm: float | None) -> tuple[Intrinsics, Assumption] | None:
    """From the sensor size (focal length x focal-plane resolution) or the 35 mm equivalent;
    None when EXIF has neither."""
    if focal_mm and plane_px_per_mm:
        f_px = focal_mm * plane_px_per_mm
        how = f"focal length {focal_mm:g} mm x {plane_px_per_mm:g} px/mm on the sensor"
    elif focal_35mm:
        f_px = focal_35mm * math.hypot(width, height) / FULL_FRAME_DIAGONAL_MM
        how = f"35 mm equivalent focal length {focal_35mm:g} mm"
    else:
        return None
    return centred(width, height, f_px), Assumption("intrinsics_from_exif",
                                                    f"{how}: f = {f_px:.1f} px")
