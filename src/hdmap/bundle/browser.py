"""What a bundle recorded by a web browser (the ``/collect`` page) cannot promise, as problems.

A browser bundle is a native bundle whose manifest has a ``browser`` object (see
docs/bundle-format.md, "What a browser can and cannot give"). Its intrinsics are estimated
from the video's resolution and a field-of-view setting, its heading comes from whatever
orientation source the browser offers, and its frame times may be the page's draw times.
:func:`browser_problems` turns those facts into warnings (and one error: a heading with no
north is no use for mapping) so ``hdmap validate`` says what the bundle is worth.
"""

from __future__ import annotations

from collections.abc import Mapping

from hdmap.errors import Problem

MANIFEST = "manifest.json"

#: orientation sources whose heading is referenced to (magnetic) north, and what each is
ABSOLUTE_SOURCES: dict[str, str] = {
    "AbsoluteOrientationSensor": "the Generic Sensor API's fused rotation (Android Chrome: "
                                 "the rotation-vector sensor, magnetic north)",
    "deviceorientationabsolute": "the deviceorientationabsolute event (Chrome: "
                                 "magnetometer fusion, magnetic north)",
    "deviceorientation-absolute": "a deviceorientation event marked absolute (magnetic north)",
    "webkitCompassHeading": "iOS Safari's webkitCompassHeading with deviceorientation's beta "
                            "and gamma (magnetic north, compass accuracy not recorded)",
}
FRAME_TIMING_OK = "requestVideoFrameCallback.captureTime"


def browser_problems(manifest: Mapping[str, object]) -> list[Problem]:
    """The warnings (and errors) a browser bundle carries; ``[]`` for any other bundle."""
    info = manifest.get("browser")
    if not isinstance(info, Mapping):
        return []
    out: list[Problem] = []
    if info.get("intrinsics", "estimated_from_fov") == "estimated_from_fov":
        fov = info.get("fov_deg")
        out.append(Problem(
            "browser.estimated_intrinsics", "intrinsics are estimated from the video's "
            f"resolution and a field of view of {fov} degrees set on the page, not calibrated: "
            "a wrong field of view scales every located distance", file="intrinsics.json",
            severity="warning",
            hint="calibrate the phone once and replace intrinsics.json, or set the field of "
                 "view the camera's data sheet gives"))
    source = str(info.get("orientation_source", "none"))
    if source in ABSOLUTE_SOURCES:
        out.append(Problem(
            "browser.orientation_reference", f"orientation from {ABSOLUTE_SOURCES[source]}; "
            "headings are magnetic (corrected with the WMM declination) and the browser gives "
            "no accuracy for them", file="orientation.csv", severity="warning",
            hint="keep the phone away from the car's metal and magnets; calibrate the compass "
                 "(figure-eight) before driving"))
    elif source == "deviceorientation-relative":
        out.append(Problem(
            "browser.orientation_not_absolute", "this browser gave only relative orientation "
            "(deviceorientation without absolute or webkitCompassHeading): its heading has no "
            "north, so no detection can be placed", file="orientation.csv",
            hint="record with Chrome on Android (AbsoluteOrientationSensor) or Safari on iOS "
                 "with motion access allowed"))
    timing = str(info.get("frame_timing", "none"))
    if timing != FRAME_TIMING_OK:
        without = info.get("frames_without_capture_time")
        some = f"{without} " if isinstance(without, int) and without > 0 else ""
        out.append(Problem(
            "browser.frame_timing", f"{some or 'the '}frame times are {timing!r}: when the "
            "page saw the frame, not when the camera captured it (tens of milliseconds late, "
            "so up to a metre at speed)", file="frames.csv", severity="warning",
            hint="use a browser with requestVideoFrameCallback (Chrome, Safari 15.4+)"))
    missing = info.get("altitude_missing_rows")
    if isinstance(missing, int) and missing > 0:
        out.append(Problem(
            "browser.no_altitude", f"{missing} GNSS fixes came without an altitude; their "
            "height_m repeats the last known one (0 before the first)", file="gnss.csv",
            severity="warning",
            hint="wait for a 3D fix before starting (the page shows the accuracy)"))
    return out
