"""A folder of geotagged photos (JPEG with EXIF GPS) -> :class:`Recording`.

Each photo is one frame and one GNSS fix at its capture time (the EXIF position is where
the photo was taken). Photos are ordered by capture time. The heading is the photo's
``GPSImgDirection`` (or the Mapillary app's compass heading) where present, else the
track's direction of travel, which also replaces a true heading more than 90 degrees from
it (``compass_against_track``); pitch and roll are assumed level. Intrinsics come from EXIF
(:func:`.camera.from_exif`) or ``hfov_deg``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from hdmap.bundle.importers.camera import from_exif, from_fov
from hdmap.bundle.importers.exif import PhotoMeta, read_photo
from hdmap.bundle.importers.recording import (
    Assumption,
    ImageFrames,
    Recording,
    Track,
    horizontal_accuracy,
)
from hdmap.bundle.importers.track import track_heading_deg
from hdmap.bundle.textcheck import quoted
from hdmap.errors import BundleError, Problem

PHOTO_SUFFIXES = (".jpg", ".jpeg")
LISTED = 5  # files named in one error message
#: a compass heading this far from the direction of travel is taken as wrong (a camera that
#: looks backward while walking forward is rarer than a compass off by half a turn)
AGAINST_TRACK_DEG = 90.0


def photo_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir()
                  if p.is_file() and p.suffix.lower() in PHOTO_SUFFIXES)


def is_photo_folder(path: Path) -> bool:
    return path.is_dir() and bool(photo_files(path)) and not (path / "manifest.json").exists()


def _names(metas: list[PhotoMeta]) -> str:
    names = [quoted(m.path.name) for m in metas[:LISTED]]
    return ", ".join(names) + (f" and {len(metas) - LISTED} more" if len(metas) > LISTED else "")


def _refuse(code: str, metas: list[PhotoMeta], what: str, hint: str, folder: Path) -> None:
    if metas:
        raise BundleError(Problem(code, f"{len(metas)} photos {what}: {_names(metas)}",
                                  file=str(folder), hint=hint))


def read_folder(folder: Path, progress: Callable[[int], None] | None = None) -> list[PhotoMeta]:
    files = photo_files(folder)
    if not files:
        raise BundleError(Problem("import.no_photos", "no .jpg or .jpeg files in the folder",
                                  file=str(folder), hint="pass a folder of JPEG photos"))
    metas = []
    for p in files:
        try:
            metas.append(read_photo(p))
        except OSError as exc:
            raise BundleError(Problem("import.unreadable", f"cannot read the photo "
                                      f"({quoted(str(exc))})", file=str(p),
                                      hint="check the file and its permissions")) from exc
        if progress is not None:
            progress(1)
    return metas


def _accuracy(metas: list[PhotoMeta], assumed: list[Assumption]) -> np.ndarray:
    h_acc = np.array([m.h_err_m if m.h_err_m is not None else np.nan for m in metas])
    dop = np.array([m.dop if m.dop is not None else np.nan for m in metas])
    return horizontal_accuracy(h_acc, dop, "photos", assumed)


def _heading(metas: list[PhotoMeta], lat: np.ndarray, lon: np.ndarray,
             assumed: list[Assumption]) -> tuple[np.ndarray, str]:
    given = [m for m in metas if m.heading_deg is not None]
    refs = {m.heading_reference for m in given}
    heading = np.array([m.heading_deg if m.heading_deg is not None and len(refs) == 1
                        else np.nan for m in metas], dtype=np.float64)
    reference = refs.pop() if len(refs) == 1 else "true"
    missing = ~np.isfinite(heading)
    if missing.any():
        track = track_heading_deg(lat, lon)
        heading[missing] = track[missing]
        assumed.append(Assumption("attitude_from_track", f"{int(missing.sum())} of "
                                  f"{len(metas)} photos have no usable GPSImgDirection"))
        if reference == "magnetic":  # the track's headings are true: one reference only
            heading = track
            reference = "true"
    given_ok = ~missing
    if reference == "true" and given_ok.any():
        given_ok &= ~_against_track(heading, lat, lon, assumed)
    if given_ok.any():
        assumed.append(Assumption("level_mount", f"{int(given_ok.sum())} photos with a "
                                  "direction and no pitch or roll"))
    return np.mod(heading, 360.0), reference


def _against_track(heading: np.ndarray, lat: np.ndarray, lon: np.ndarray,
                   assumed: list[Assumption]) -> np.ndarray:
    """Photos whose compass heading points more than :data:`AGAINST_TRACK_DEG` away from
    the direction of travel (a compass off by half a turn, as the Mapillary app's 2014
    iPhone headings of OpenSfM's Lund walk are): their heading becomes the track's (in
    place) and ``compass_against_track`` says how many. True headings only."""
    track = track_heading_deg(lat, lon)
    diff = np.abs((heading - track + 180.0) % 360.0 - 180.0)
    against = np.isfinite(diff) & (diff > AGAINST_TRACK_DEG)
    if against.any():
        heading[against] = track[against]
        assumed.append(Assumption("compass_against_track", f"{int(against.sum())} of "
                                  f"{len(heading)} photos, median "
                                  f"{float(np.median(diff[against])):.0f} deg off"))
    return against


def import_photos(folder: Path, hfov_deg: float | None = None,
                  progress: Callable[[int], None] | None = None) -> Recording:
    """Read every JPEG in ``folder``; :class:`BundleError` with an ``import.*`` code when the
    photos cannot make a bundle (no GPS, no time, fewer than two, mixed sizes)."""
    metas = read_folder(folder, progress)
    _refuse("import.photo_no_gps", [m for m in metas if m.lat_deg is None or m.lon_deg is None],
            "have no EXIF GPS position", "geotag them, or move them out of the folder", folder)
    _refuse("import.photo_no_time", [m for m in metas if m.t_ns is None],
            "have no capture time (DateTimeOriginal or GPS time)",
            "set the time in EXIF, or move them out of the folder", folder)
    _refuse("import.photo_no_size", [m for m in metas if m.width is None],
            "have no ExifImageWidth/ExifImageLength", "re-save them with their EXIF", folder)
    if len(metas) < 2:
        raise BundleError(Problem("import.too_few_photos", f"{len(metas)} photo; a track "
                                  "needs at least two", file=str(folder),
                                  hint="pass a folder with two or more photos"))
    metas.sort(key=lambda m: (m.t_ns, m.path.name))
    sizes = {(m.width, m.height, m.orientation >= 5) for m in metas}
    if len(sizes) > 1:
        raise BundleError(Problem("import.mixed_cameras", f"photos of {len(sizes)} sizes or "
                                  "orientations; one bundle has one camera", file=str(folder),
                                  hint="import each camera's (or each orientation's) photos "
                                       "from its own folder"))
    assumed: list[Assumption] = [Assumption("order_from_time", f"{len(metas)} photos")]
    first = metas[0]
    w, h = int(first.width or 0), int(first.height or 0)
    if first.orientation >= 5:  # EXIF orientations 5..8: the decoded image is rotated 90 deg
        w, h = h, w
    if hfov_deg is not None:
        k, why = from_fov(w, h, hfov_deg)
    else:
        got = from_exif(w, h, first.focal_mm, first.focal_35mm, first.plane_px_per_mm)
        if got is None:
            raise BundleError(Problem(
                "import.no_intrinsics", "EXIF has no focal length (35 mm equivalent or "
                "focal-plane resolution)", file=str(first.path),
                hint="give the camera's horizontal field of view with --fov-deg"))
        k, why = got
    assumed.append(why)
    lat = np.array([m.lat_deg for m in metas], dtype=np.float64)
    lon = np.array([m.lon_deg for m in metas], dtype=np.float64)
    height = np.array([m.height_msl_m if m.height_msl_m is not None else 0.0 for m in metas])
    assumed.append(Assumption("height_above_msl", "EXIF GPSAltitude" + (
        "; photos without one at 0 m" if any(m.height_msl_m is None for m in metas) else "")))
    h_acc = _accuracy(metas, assumed)
    zones = sorted({m.utc_offset_s for m in metas if m.utc_offset_s is not None})
    if zones:
        assumed.append(Assumption("time_zone_assumed", "UTC offsets " + ", ".join(
            f"{z / 3600:+g} h" for z in zones)))
    heading, reference = _heading(metas, lat, lon, assumed)
    t_ns = np.array([m.t_ns for m in metas], dtype=np.int64)
    track = Track(t_ns=t_ns, lat_deg=lat, lon_deg=lon, height_m=height, h_acc_m=h_acc,
                  speed_mps=np.full(len(metas), np.nan), bearing_deg=np.full(len(metas), np.nan),
                  provider="exif")
    return Recording(source="photos", device_model=first.model, track=track,
                     frames=ImageFrames(t_ns=t_ns, files=[m.path for m in metas]),
                     intrinsics=k, attitude_t_ns=t_ns, heading_deg=heading,
                     heading_reference=reference, assumed=assumed,
                     sources=[m.path.name for m in metas])
