"""Read a CSV stream into typed numpy columns, reporting each bad row instead of crashing.

``required`` columns must be present in the header and hold a finite number in every row;
``optional`` columns may be absent or empty (read as NaN); in a phone log (not ``strict``) a
damaged optional value is read as missing, counted (``damaged_values``) and warned about, and
its row kept. The integer time column (``time``,
by default ``t_ns``) is parsed exactly as int64: ASCII digits only (``str.isdigit`` also takes
Arabic-Indic or superscript digits that ``int`` refuses) and at most int64's largest value.
The bytes are checked first (:func:`hdmap.bundle.textcheck.checked_text`: encoding, empty file,
line length); values echoed in messages are escaped and cut to 200 characters. A row whose
required value is not a number, or is NaN or infinite, is dropped and reported; ``strict``
makes that an error (native bundles), otherwise a warning (real phone logs, where damaged rows
happen).
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from hdmap.bundle.textcheck import checked_text, quoted, shown
from hdmap.errors import BundleError, Problem, Severity

MAX_ROW_PROBLEMS = 20  # per column; the count of skipped rows is always exact
INT64_MAX = "9223372036854775807"


@dataclass(slots=True)
class Table:
    t_ns: NDArray[np.int64]
    columns: dict[str, NDArray[np.float64]]
    text: dict[str, NDArray[np.str_]]
    line: NDArray[np.int64]
    skipped: int
    problems: list[Problem] = field(default_factory=list)
    damaged_values: int = 0  # optional values of kept rows read as missing (phone logs)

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
    data = checked_text(data, file)
    try:
        df = pd.read_csv(io.BytesIO(data), dtype=str, keep_default_na=False, na_filter=False,
                         skipinitialspace=True)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError,
            ValueError, OverflowError) as exc:
        raise header_error(file, f"cannot be parsed as CSV ({shown(exc)})") from exc
    missing = [c for c in (time, *required, *text_columns) if c not in df.columns]
    if missing:
        raise header_error(file, f"header lacks column(s) {', '.join(missing)}; it has "
                                 f"{shown(', '.join(map(str, df.columns))) or 'none'}")
    severity: Severity = "error" if strict else "warning"
    problems: list[Problem] = []
    raw_t = df[time].to_numpy(dtype=str)
    t_ok = integer_text(raw_t)
    bad = ~t_ok
    _report(problems, ~t_ok, raw_t, time, "csv.bad_value", "is not an integer timestamp",
            file, severity)
    columns: dict[str, NDArray[np.float64]] = {}
    damaged_values = 0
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
        as_missing = not strict and name not in required
        after = "; read as missing" if as_missing else ""
        _report(problems, not_number | required_gap, raw, name, "csv.bad_value",
                "is not a number" + after, file, severity)
        _report(problems, non_finite, raw, name, "csv.non_finite", "is NaN or infinite" + after,
                file, severity)
        damaged = not_number | non_finite
        if not as_missing:
            bad |= damaged | required_gap
        else:  # a phone log's damaged optional value: read as missing, counted, warned about
            values = np.where(damaged, np.nan, values)
            damaged_values += int(damaged.sum())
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
        damaged_values=damaged_values,
    )


def _report(problems: list[Problem], mask: NDArray[np.bool_], raw: NDArray[np.str_], column: str,
            code: str, what: str, file: str, severity: Severity) -> None:
    for i in np.flatnonzero(mask)[:MAX_ROW_PROBLEMS]:
        problems.append(Problem(code, f"column {quoted(column)} value {quoted(raw[i])} {what}",
                                file=file,
                                row=int(i) + 2, severity=severity,
                                hint="write a finite number in every required column; "
                                     "leave optional ones empty when unknown"))


def integer_text(raw: NDArray[np.str_]) -> NDArray[np.bool_]:
    """Which cells are a non-negative integer that fits int64, in ASCII digits."""
    if raw.size == 0:
        return np.zeros(0, dtype=bool)
    length = np.char.str_len(raw)
    ascii_digits = np.array([s.isascii() for s in raw.tolist()]) & np.char.isdigit(raw)
    fits = (length < 19) | ((length == 19) & (raw <= INT64_MAX))
    return ascii_digits & fits & (length > 0)


def header_error(file: str, message: str) -> BundleError:
    return BundleError(Problem("csv.bad_header", message, file=file, row=1,
                               hint="see docs/bundle-format.md for each file's columns"))
