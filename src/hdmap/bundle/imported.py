"""What an imported recording (``hdmap import``) lacked and had estimated, as warnings.

An imported bundle is a native bundle whose manifest has an ``import`` object: the source
kind, the files read and ``assumed``, one entry per estimate (code and detail).
:func:`import_problems` turns each entry into an ``import.<code>`` warning so that
``hdmap validate`` and the job say what the bundle is worth (docs/bundle-format.md,
"Imported recordings").
"""

from __future__ import annotations

from collections.abc import Mapping

from hdmap.errors import Problem

#: assumption code -> (file it concerns, what it means, what would remove it)
ASSUMPTIONS: dict[str, tuple[str, str, str]] = {
    "attitude_from_track": (
        "orientation.csv", "the source has no orientation: the camera heading is the "
        "track's direction of travel, the camera looks forward and level",
        "mount the camera facing forward and level, or use a source with an IMU"),
    "compass_against_track": (
        "orientation.csv", "photos whose compass heading (GPSImgDirection or the Mapillary "
        "app's) points more than 90 degrees from the track's direction of travel take the "
        "track's heading (the camera is taken to look forward)",
        "check the phone's compass (calibrate it), or set GPSImgDirection"),
    "level_mount": (
        "orientation.csv", "the heading comes from the source but pitch and roll are "
        "assumed level (no IMU)", "keep the camera level, or use a source with an IMU"),
    "intrinsics_from_exif": (
        "intrinsics.json", "intrinsics come from the EXIF focal length (35 mm equivalent or "
        "sensor size), principal point at the centre, no lens distortion",
        "calibrate the camera once and replace intrinsics.json"),
    "intrinsics_from_camera_mode": (
        "intrinsics.json", "intrinsics come from the table of known camera modes (nominal "
        "lens, not a calibration of this unit)",
        "calibrate the camera once and replace intrinsics.json in the bundle"),
    "intrinsics_from_fov": (
        "intrinsics.json", "intrinsics come from a field of view given on the command "
        "line, no lens distortion",
        "calibrate the camera once and replace intrinsics.json in the bundle"),
    "height_above_msl": (
        "gnss.csv", "the source gives heights above mean sea level; they are written as "
        "ellipsoidal heights without a geoid correction (off by the geoid undulation, "
        "up to +-100 m, e.g. about 40 m in Germany)",
        "map objects' heights inherit the offset; correct gnss.csv with a geoid model "
        "where they matter"),
    "accuracy_from_dop": (
        "gnss.csv", "h_acc_m is estimated from the dilution of precision (DOP x 5 m)",
        "record with a source that writes the horizontal accuracy"),
    "accuracy_default": (
        "gnss.csv", "the source gives no accuracy: h_acc_m is a default",
        "record with a source that writes the horizontal accuracy"),
    "time_zone_assumed": (
        "frames.csv", "capture times are local time without a UTC offset; the offset was "
        "taken from the GPS time or assumed", "set the camera's clock and time zone"),
    "clock_offset_estimated": (
        "manifest.json", "the offset between the camera clock and the track was estimated",
        "check camera.clock_offset_ns in manifest.json and correct it there"),
    "clock_offset_assumed": (
        "frames.csv", "the video's start on UTC was taken from its creation time (mvhd: 1 s "
        "resolution, often local time), the start of its GPS log or the track, not measured",
        "check that the frames match the track; set the offset with hdmap import "
        "--clock-offset-s"),
    "frames_outside_track": (
        "frames.csv", "video frames before the first or after the last fix of the track are "
        "left out (they cannot be placed)", "record the track for the whole video"),
    "nmea_lines_skipped": (
        "gnss.csv", "NMEA lines with a missing or wrong checksum or unreadable fields were "
        "skipped", "check the track file (a damaged copy, or a converter that writes no "
        "checksums)"),
    "gpx_points_skipped": (
        "gnss.csv", "GPX track points without a time, with <fix>none</fix> or with a "
        "lat / lon that is no coordinate (lat=\"nan\") were skipped",
        "export the track with times"),
    "height_assumed": (
        "gnss.csv", "fixes without a height are written at 0 m",
        "record GGA sentences or GPX <ele> for heights"),
    "imu_axes_assumed": (
        "accel.csv", "the source names its IMU axes only as the camera's: they are taken as "
        "the camera frame (x right, y down, z forward)",
        "check one drive's gravity (y about -9.8 m/s^2 for a level camera)"),
    "order_from_time": (
        "frames.csv", "photos are ordered by capture time; headings between photos far "
        "apart are rough", "take photos at short, regular intervals"),
}


def import_problems(manifest: Mapping[str, object]) -> list[Problem]:
    """The warnings an imported bundle carries; ``[]`` for any other bundle."""
    info = manifest.get("import")
    if not isinstance(info, Mapping):
        return []
    out: list[Problem] = []
    assumed = info.get("assumed", [])
    for entry in assumed if isinstance(assumed, list) else []:
        if not isinstance(entry, Mapping):
            continue
        code = str(entry.get("code", ""))
        file, meaning, hint = ASSUMPTIONS.get(code, ("manifest.json", "an assumption", ""))
        detail = entry.get("detail")
        out.append(Problem(f"import.{code}", meaning + (f" ({detail})" if detail else ""),
                           file=file, severity="warning", hint=hint or None))
    return out
