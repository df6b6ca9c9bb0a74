"""Session bundles: the format, its readers and its validator."""

from hdmap.bundle.model import (
    AttitudeTrack,
    Frames,
    GnssTrack,
    Intrinsics,
    Session,
    Vector3Stream,
)
from hdmap.bundle.open import ReadOptions, load_session
from hdmap.bundle.validate import Report, read_session, validate

__all__ = [
    "AttitudeTrack",
    "Frames",
    "GnssTrack",
    "Intrinsics",
    "ReadOptions",
    "Report",
    "Session",
    "Vector3Stream",
    "load_session",
    "read_session",
    "validate",
]
