"""Reader for Android GnssLogger logs (app versions v1.4 to v3.x).

The column names of each record type come from the log's own ``# Type,col,...`` header lines,
never from fixed positions: v1.4 writes ``Fix,Provider,Latitude,...,(UTC)TimeInMs``, v2 and v3
write ``LatitudeDegrees``, ``UnixTimeMillis``, ``elapsedRealtimeNanos``, ... Providers GPS, FLP and
NLP are interleaved; all are kept, and :meth:`GnssTrack.preferred` picks one.

Times: ``Fix`` rows use ``UnixTimeMillis`` (v1.4: ``(UTC)TimeInMs``); sensor rows use
``utcTimeMillis``. Both are Unix epoch milliseconds; they become ``t_ns``.
A row with the wrong number of fields or an unreadable required value is skipped, counted and
reported as a warning (``gnsslogger.damaged_row``): real logs contain such rows. A damaged
optional value (a real Pixel 4 log has altitude ``-29co.199999``) is read as missing, counted
in ``damaged_values`` and warned about (``gnsslogger.damaged_value``); the row is kept. A row
whose time lies outside 2000..2100 is skipped and warned about
(``gnsslogger.time_out_of_range``). The bytes are checked first (UTF-8, line length).
"""

from __future__ import annotations

import csv
import io
import re
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from hdmap.bundle.model import AttitudeTrack, GnssTrack, Session, Vector3Stream
from hdmap.bundle.textcheck import checked_text, escaped, quoted, shown
from hdmap.errors import BundleError, Problem

FIX_ALIASES = {
    "provider": ("Provider",),
    "lat_deg": ("LatitudeDegrees", "Latitude"),
    "lon_deg": ("LongitudeDegrees", "Longitude"),
    "height_m": ("AltitudeMeters", "Altitude"),
    "speed_mps": ("SpeedMps", "Speed"),
    "h_acc_m": ("AccuracyMeters", "Accuracy"),
    "bearing_deg": ("BearingDegrees", "Bearing"),
    "v_acc_m": ("VerticalAccuracyMeters",),
    "time_ms": ("UnixTimeMillis", "(UTC)TimeInMs", "utcTimeMillis"),
}
FIX_REQUIRED = ("lat_deg", "lon_deg", "time_ms")
FIX_OPTIONAL = ("height_m", "speed_mps", "h_acc_m", "bearing_deg", "v_acc_m")
#: plausible recording times, Unix epoch ms (2000-01-01 .. 2100-01-01 UTC)
PLAUSIBLE_MS = (946_684_800_000.0, 4_102_444_800_000.0)
CHUNK_ROWS = 200_000  # rows of one record type parsed at a time
SENSOR_TYPES = {  # record type -> (session attribute, unit); calibrated forms win
    "Accel": ("accel", "m/s^2"), "UncalAccel": ("accel", "m/s^2"),
    "Gyro": ("gyro", "rad/s"), "UncalGyro": ("gyro", "rad/s"),
    "Mag": ("mag", "uT"), "UncalMag": ("mag", "uT"),
}
ORIENTATION_TYPE = "OrientationDeg"
_AXIS = re.compile(r"^(?:Uncal)?(?:Accel|Gyro|Mag)([XYZ])")


@dataclass(slots=True)
class _Records:
    """One record type's rows, kept as their lines until a column is needed: a list of split
    fields costs ten times the log's size, a line costs one pointer (splitlines made it)."""

    header: list[str]
    rows: list[str] = field(default_factory=list)  # whole lines, ``Kind,`` included
    lines: list[int] = field(default_factory=list)
    damaged: list[int] = field(default_factory=list)

    def strings(self, idx: int) -> NDArray[np.object_]:
        """Field ``idx`` (of the header) of every row, parsed by pandas' C reader in chunks."""
        parts = [self._chunk(self.rows[k:k + CHUNK_ROWS], idx + 1)
                 for k in range(0, len(self.rows), CHUNK_ROWS)]
        return np.concatenate(parts) if parts else np.empty(0, dtype=object)

    def _chunk(self, rows: list[str], col: int) -> NDArray[np.object_]:
        df = pd.read_csv(io.StringIO("\n".join(rows)), header=None,
                         names=list(range(len(self.header) + 1)), usecols=[col], dtype=str,
                         keep_default_na=False, na_filter=False, quoting=csv.QUOTE_NONE,
                         skip_blank_lines=False)
        out = df[col].fillna("").to_numpy(dtype=object)
        if len(out) != len(rows):  # a row pandas reads differently: split it ourselves
            out = np.array([r.split(",")[col] for r in rows], dtype=object)
        return out


def looks_like_gnsslogger(head: bytes) -> bool:
    text = head.decode("utf-8", errors="replace")
    return "# Header Description" in text or bool(re.search(r"^# ?Fix,", text, re.M))


def parse(data: bytes, file: str, session: Session) -> None:
    """Fill ``session``'s gnss, orientation and IMU streams from a GnssLogger log."""
    text = checked_text(data, file).decode("utf-8")
    wanted = {"Fix", ORIENTATION_TYPE, *SENSOR_TYPES}
    records: dict[str, _Records] = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line:
            continue
        if line[0] == "#":
            body = line[1:].strip()
            kind = body.split(",", 1)[0]
            if kind in wanted and "," in body:
                records.setdefault(kind, _Records(header=body.split(",")[1:])).header = (
                    body.split(",")[1:])
            continue
        kind, _, rest = line.partition(",")
        if kind not in wanted:
            continue
        rec = records.get(kind)
        if rec is None:
            session.problems.append(Problem(
                "gnsslogger.no_header", f"{kind} row before any '# {kind},...' header line",
                file=file, row=lineno, severity="warning",
                hint="export the log with the app's header (GnssLogger writes it by default)"))
            records[kind] = rec = _Records(header=[])
        if rest.count(",") + 1 != len(rec.header):
            rec.damaged.append(lineno)
            continue
        rec.rows.append(line)
        rec.lines.append(lineno)
    records = {k: r for k, r in records.items() if r.rows or r.damaged}
    if "Fix" in records:
        session.gnss = _fixes(records["Fix"], file, session)
    if ORIENTATION_TYPE in records:
        session.attitude = _orientation(records[ORIENTATION_TYPE], file, session)
    for kind in ("UncalAccel", "Accel", "UncalGyro", "Gyro", "UncalMag", "Mag"):
        if kind in records and records[kind].rows:
            attr, unit = SENSOR_TYPES[kind]
            stream = _vector(kind, records[kind], file, unit, session)
            if stream is not None:
                setattr(session, attr, stream)


def _column(rec: _Records, names: tuple[str, ...]) -> int | None:
    for name in names:
        if name in rec.header:
            return rec.header.index(name)
    return None


def _numbers(rec: _Records, idx: int | None) -> NDArray[np.float64]:
    if idx is None:
        return np.full(len(rec.rows), np.nan)
    return pd.to_numeric(pd.Series(rec.strings(idx), dtype=object),
                         errors="coerce").to_numpy(dtype=np.float64)


def _damage(rec: _Records, bad: NDArray[np.bool_], kind: str, file: str,
            session: Session) -> int:
    lines = rec.damaged + [rec.lines[i] for i in np.flatnonzero(bad)]
    for lineno in sorted(lines)[:20]:
        session.problems.append(Problem(
            "gnsslogger.damaged_row", f"{kind} row is damaged (wrong field count or unreadable "
            "value); skipped", file=file, row=lineno, severity="warning",
            hint="nothing to do if rare; many such rows mean the log file was truncated"))
    return len(lines)


def _implausible_time(rec: _Records, t_ms: NDArray[np.float64], kind: str, file: str,
                      session: Session) -> NDArray[np.bool_]:
    """Rows with a readable time outside 2000..2100 (warned about; the caller skips them)."""
    lo, hi = PLAUSIBLE_MS
    out = np.isfinite(t_ms) & ((t_ms < lo) | (t_ms >= hi))
    for i in np.flatnonzero(out)[:20]:
        session.problems.append(Problem(
            "gnsslogger.time_out_of_range", f"{kind} row time {t_ms[i]:.0f} ms is outside "
            "2000..2100; skipped", file=file, row=rec.lines[i], severity="warning",
            hint="the phone's clock was not set; set it and record again"))
    return out


def _damaged_values(rec: _Records, idx: dict[str, int | None], v: dict[str, NDArray[np.float64]],
                    keep: NDArray[np.bool_], file: str, session: Session) -> int:
    """Damaged optional values of kept rows: set to NaN in ``v``, warned about, counted."""
    count = 0
    for name in FIX_OPTIONAL:
        i = idx[name]
        if i is None:
            continue
        raw = rec.strings(i).astype(str)
        damaged = keep & ~np.isfinite(v[name]) & (np.char.strip(raw) != "") & (
            np.char.lower(raw) != "nan")
        for k in np.flatnonzero(damaged)[:20]:
            session.problems.append(Problem(
                "gnsslogger.damaged_value", f"Fix column {quoted(rec.header[i])} value "
                f"{quoted(raw[k])} is not a number; read as missing", file=file,
                row=rec.lines[k], severity="warning",
                hint="nothing to do if rare; the fix is kept without this value"))
        v[name] = np.where(damaged, np.nan, v[name])
        count += int(damaged.sum())
    return count


def _fixes(rec: _Records, file: str, session: Session) -> GnssTrack:
    idx = {k: _column(rec, v) for k, v in FIX_ALIASES.items()}
    missing = [k for k in FIX_REQUIRED if idx[k] is None]
    if missing:
        raise BundleError(Problem(
            "csv.bad_header", f"Fix header lacks {', '.join(missing)}: "
            f"{shown(','.join(rec.header))}",
            file=file, hint="this GnssLogger version is not known; please report it"))
    v = {k: _numbers(rec, i) for k, i in idx.items() if k != "provider"}
    bad = ~np.isfinite(v["lat_deg"]) | ~np.isfinite(v["lon_deg"]) | ~np.isfinite(v["time_ms"])
    skipped = _damage(rec, bad, "Fix", file, session)
    late = _implausible_time(rec, v["time_ms"], "Fix", file, session)
    skipped += int(late.sum())
    keep = ~bad & ~late
    damaged_values = _damaged_values(rec, idx, v, keep, file, session)
    pi = idx["provider"]
    provider = np.array([escaped(p) for p in rec.strings(pi)] if pi is not None
                        else ["GPS"] * len(rec.rows), dtype="<U8")
    return GnssTrack(
        name="gnss", file=file, t_ns=ns_from_ms(v["time_ms"][keep]),
        line=np.array(rec.lines, dtype=np.int64)[keep], skipped=skipped,
        damaged_values=damaged_values,
        lat_deg=v["lat_deg"][keep], lon_deg=v["lon_deg"][keep], height_m=v["height_m"][keep],
        h_acc_m=v["h_acc_m"][keep], v_acc_m=v["v_acc_m"][keep],
        speed_mps=v["speed_mps"][keep], bearing_deg=v["bearing_deg"][keep],
        provider=provider[keep],
    )


def ns_from_ms(ms: NDArray[np.float64]) -> NDArray[np.int64]:
    """Epoch milliseconds (float, possibly fractional) to exact integer nanoseconds."""
    whole = np.floor(ms)
    return whole.astype(np.int64) * 1_000_000 + np.round((ms - whole) * 1e6).astype(np.int64)


def _times(rec: _Records) -> NDArray[np.float64]:
    return _numbers(rec, _column(rec, ("utcTimeMillis", "UnixTimeMillis")))


def _orientation(rec: _Records, file: str, session: Session) -> AttitudeTrack:
    t = _times(rec)
    cols = [_numbers(rec, _column(rec, (n,))) for n in ("yawDeg", "pitchDeg", "rollDeg")]
    values = np.column_stack(cols) if rec.rows else np.empty((0, 3))
    bad = ~np.isfinite(t) | ~np.isfinite(values).all(axis=1)
    skipped = _damage(rec, bad, ORIENTATION_TYPE, file, session)
    late = _implausible_time(rec, t, ORIENTATION_TYPE, file, session)
    skipped += int(late.sum())
    keep = ~bad & ~late
    return AttitudeTrack(
        name="orientation", file=file, t_ns=ns_from_ms(t[keep]),
        line=np.array(rec.lines, dtype=np.int64)[keep], skipped=skipped, values=values[keep],
        convention="android_orientation_deg", heading_reference="magnetic")


def _vector(kind: str, rec: _Records, file: str, unit: str,
            session: Session) -> Vector3Stream | None:
    axes = {m.group(1): i for i, h in enumerate(rec.header) if (m := _AXIS.match(h))}
    if set(axes) != {"X", "Y", "Z"}:
        return None
    t = _times(rec)
    xyz = np.column_stack([_numbers(rec, axes[a]) for a in "XYZ"])
    bad = ~np.isfinite(t) | ~np.isfinite(xyz).all(axis=1)
    skipped = _damage(rec, bad, kind, file, session)
    late = _implausible_time(rec, t, kind, file, session)
    skipped += int(late.sum())
    keep = ~bad & ~late
    name = SENSOR_TYPES[kind][0]
    return Vector3Stream(name=name, file=file, t_ns=ns_from_ms(t[keep]),
                         line=np.array(rec.lines, dtype=np.int64)[keep], skipped=skipped,
                         xyz=xyz[keep], unit=unit)
