"""Reader for the native bundle v1 streams (``gnss.csv``, ``orientation.csv``, ...).

Native bundles are written by our own app, so a bad value is an error, not a skipped row.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hdmap.bundle.csvtable import Table, read_table
from hdmap.bundle.fs import BundleFS
from hdmap.bundle.model import AttitudeTrack, GnssTrack, Session, TableStream, Vector3Stream
from hdmap.bundle.textcheck import escaped
from hdmap.errors import BundleError

PROVIDER_CHARS = 16

GNSS_FILE = "gnss.csv"
ORIENTATION_FILE = "orientation.csv"
VECTOR_FILES = {"accel": ("accel.csv", "m/s^2"), "gyro": ("gyro.csv", "rad/s"),
                "mag": ("mag.csv", "uT")}
OPTIONAL_TABLES = {
    "obd": ("obd.csv", ("speed_mps",), ()),
    "cell": ("cell.csv", ("rssi_dbm",), ("mcc", "mnc", "cell_id")),
}
STREAM_FILES = frozenset(
    [GNSS_FILE, ORIENTATION_FILE, *(f for f, _ in VECTOR_FILES.values()),
     *(spec[0] for spec in OPTIONAL_TABLES.values())])
ORIENTATION_COLUMNS = {
    "quat_ned_from_body": ("qw", "qx", "qy", "qz"),
    "quat_enu_from_body": ("qw", "qx", "qy", "qz"),
    "quat_nwu_from_body": ("qw", "qx", "qy", "qz"),
    "android_orientation_deg": ("azimuth_deg", "pitch_deg", "roll_deg"),
}


def gnss_from_table(table: Table, file: str, provider: np.ndarray | None = None) -> GnssTrack:
    c = table.columns
    return GnssTrack(
        name="gnss", file=file, t_ns=table.t_ns, line=table.line, skipped=table.skipped,
        damaged_values=table.damaged_values,
        lat_deg=c["lat_deg"], lon_deg=c["lon_deg"], height_m=c["height_m"],
        h_acc_m=c["h_acc_m"], v_acc_m=c["v_acc_m"], speed_mps=c["speed_mps"],
        bearing_deg=c["bearing_deg"],
        provider=provider if provider is not None else np.array(
            [escaped(str(p)[:PROVIDER_CHARS]) for p in table.text["provider"]], dtype=str),
    )


def _read(fs: BundleFS, file: str, *args: Any, **kw: Any) -> Table | None:
    if not fs.exists(file):
        return None
    return read_table(fs.read_text(file), file, *args, text_checked=True, **kw)


def read_native_streams(fs: BundleFS, manifest: dict[str, Any], session: Session) -> None:
    """Fill ``session`` with the native CSV streams present in ``fs``; collects problems."""
    def guarded(fn: Any) -> None:
        try:
            fn()
        except BundleError as exc:
            session.problems.extend(exc.problems)

    def gnss() -> None:
        t = _read(fs, GNSS_FILE, ("lat_deg", "lon_deg", "height_m", "h_acc_m"),
                  ("v_acc_m", "speed_mps", "bearing_deg"), ("provider",))
        if t is not None:
            session.problems.extend(t.problems)
            session.gnss = gnss_from_table(t, GNSS_FILE)

    def orientation() -> None:
        spec = manifest.get("sensors", {}).get("orientation", {})
        convention = spec.get("convention", "quat_ned_from_body")
        cols = ORIENTATION_COLUMNS.get(convention, ORIENTATION_COLUMNS["quat_ned_from_body"])
        t = _read(fs, ORIENTATION_FILE, cols)
        if t is not None:
            session.problems.extend(t.problems)
            session.attitude = AttitudeTrack(
                name="orientation", file=ORIENTATION_FILE, t_ns=t.t_ns, line=t.line,
                skipped=t.skipped, values=np.column_stack([t.columns[c] for c in cols]),
                convention=convention, heading_reference=spec.get("heading_reference", "true"))

    def vectors() -> None:
        for name, (file, unit) in VECTOR_FILES.items():
            t = _read(fs, file, ("x", "y", "z"))
            if t is not None:
                session.problems.extend(t.problems)
                xyz = np.column_stack([t.columns["x"], t.columns["y"], t.columns["z"]])
                setattr(session, name, Vector3Stream(name=name, file=file, t_ns=t.t_ns,
                                                     line=t.line, skipped=t.skipped, xyz=xyz,
                                                     unit=unit))

    def tables() -> None:
        for name, (file, cols, text) in OPTIONAL_TABLES.items():
            t = _read(fs, file, cols, (), text)
            if t is not None:
                session.problems.extend(t.problems)
                session.extra[name] = TableStream(name=name, file=file, t_ns=t.t_ns, line=t.line,
                                                  skipped=t.skipped, columns=t.columns)

    for part in (gnss, orientation, vectors, tables):
        guarded(part)
