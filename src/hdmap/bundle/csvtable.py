"""Read a CSV stream into typed numpy columns, reporting each bad row instead of crashing.

``required`` columns must be present in the header and hold a finite number in every row;
``optional`` columns may be absent or empty (read as NaN). The integer time column (``time``,
by default ``t_ns``) is parsed exactly as int64. A row whose required value is not a number, or
is NaN or infinite, is dropped and reported; ``strict`` makes that an error (native bundles),
otherwise a warning (real phone logs, where damaged rows happen).
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from hdmap.errors import BundleError, Problem, Severity

MAX_ROW_PROBLEMS = 20  # per column; the count of skipped rows is always exact


@dataclass(slots=True)
class Table:
    t_ns: NDArray[np.int64]
    columns: dict[str, NDArray[np.float64]]
    text: dict[str, NDArray[np.str_]]
    line: NDArray[np.int64]
    skipped: int
    problems: list[Problem] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.line.shape[0])


def read_table(
    data: bytes,
    file: str,
    required: tuple[str, ...],
    optional: tuple[str, ...] = (),
    text_columns: tuple[str, ...] = (),
    *,
    time: str = "t_ns",
    strict: bool = True,
    negative_is_missing: tuple[str, ...] = (),
) -> Table:
    """Parse ``data`` (CSV with a header row) into a :class:`Table` of the valid rows."""
    try:
        df = pd.read_csv(io.BytesIO(data), dtype=str, keep_default_na=False, na_filter=False,
                         skipinitialspace=True)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise header_error(file, f"cannot be parsed as CSV ({exc})") from exc
    missing = [c for c in (time, *required, *text_columns) if c not in df.columns]
    if missing:
        raise header_error(file, f"header lacks column(s) {', '.join(missing)}; it has "
                                 f"{', '.join(map(str, df.columns)) or 'none'}")
    severity: Severity = "error" if strict else "warning"
    problems: list[Problem] = []
    raw_t = df[time].to_numpy(dtype=str)
    t_ok = np.char.isdigit(raw_t) & (np.char.str_len(raw_t) <= 19)
    bad = ~t_ok
    _report(problems, ~t_ok, raw_t, time, "csv.bad_value", "is not an integer timestamp",
            file, severity)
    columns: dict[str, NDArray[np.float64]] = {}
    n = len(df)
    for name in (*required, *optional):
        if name not in df.columns:
            columns[name] = np.full(n, np.nan)
            continue
        raw = df[name].to_numpy(dtype=str)
        values = pd.to_numeric(df[name], errors="coerce").to_numpy(dtype=np.float64)
        empty = raw == ""
        literal_nan = np.char.lower(raw) == "nan"
        not_number = np.isnan(values) & ~empty & ~literal_nan
        non_finite = (~np.isfinite(values) & ~empty & ~not_number)
        required_gap = empty if name in required else np.zeros(n, dtype=bool)
        _report(problems, not_number | required_gap, raw, name, "csv.bad_value",
                "is not a number", file, severity)
        _report(problems, non_finite, raw, name, "csv.non_finite", "is NaN or infinite",
                file, severity)
        bad |= not_number | non_finite | required_gap
        if name in negative_is_missing:
            values = np.where(values < 0, np.nan, values)
        columns[name] = values
    keep = ~bad
    t_ns = np.zeros(int(keep.sum()), dtype=np.int64)
    if keep.any():
        t_ns = raw_t[keep].astype(np.int64)
    return Table(
        t_ns=t_ns,
        columns={k: v[keep] for k, v in columns.items()},
        text={c: df[c].to_numpy(dtype=str)[keep] for c in text_columns},
        line=np.flatnonzero(keep).astype(np.int64) + 2,
        skipped=int(bad.sum()),
        problems=problems,
    )


def _report(problems: list[Problem], mask: NDArray[np.bool_], raw: NDArray[np.str_], column: str,
            code: str, what: str, file: str, severity: Severity) -> None:
    for i in np.flatnonzero(mask)[:MAX_ROW_PROBLEMS]:
        problems.append(Problem(code, f"column {column!r} value {raw[i]!r} {what}", file=file,
                                row=int(i) + 2, severity=severity,
                                hint="write a finite number in every required column; "
                                     "leave optional ones empty when unknown"))


def header_error(file: str, message: str) -> BundleError:
    return BundleError(Problem("csv.bad_header", message, file=file, row=1,
                               hint="see docs/bundle-format.md for each file's columns"))
