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

A row with fewer fields than the header (a line cut short: ``t,lat,lon`` under a nine-column
header) is ``csv.short_row``: where a required column (the time, a required or text column)
is among the missing ones the row is dropped and reported like a damaged required value
(error, warning in a phone log); where only optional or unread columns are missing the row is
kept, those values read as empty, and a warning names them. Missing cells are never told from
empty ones by the parser (it fills a short row with empty strings), so the fields of each line
are counted: a comparison of comma and line counts answers for a file without quotes and
without short rows, a :mod:`csv` pass over the lines (a quarter of the parse's time) otherwise.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from hdmap.bundle.textcheck import checked_text, quoted, shown
from hdmap.errors import BundleError, Problem, Severity

MAX_ROW_PROBLEMS = 20  # per column; the count of skipped rows is always exact
CHUNK_ROWS = 100_000  # rows parsed at a time
INT64_MAX = "9223372036854775807"


@dataclass(slots=True)
class Table:
    t_ns: NDArray[np.int64]
    columns: dict[str, NDArray[np.float64]]
    text: dict[str, NDArray[np.object_]]  # Python strings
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
    text_checked: bool = False,
) -> Table:
    """Parse ``data`` (CSV with a header row) into a :class:`Table` of the valid rows.

    ``text_checked``: ``data`` already passed :func:`checked_text` (``BundleFS.read_text``).

    Read in chunks of :data:`CHUNK_ROWS` rows and kept as numpy columns only, so memory is
    bounded by the file's numbers, not by its strings (a cell is never widened to the longest
    cell of its column).
    """
    if not text_checked:
        data = checked_text(data, file)
    reader = _Reader(file, required, optional, text_columns, time, strict, negative_is_missing)
    try:
        head = pd.read_csv(io.BytesIO(data), dtype=str, keep_default_na=False, na_filter=False,
                           skipinitialspace=True, nrows=0)
        missing = [c for c in (time, *required, *text_columns) if c not in head.columns]
        if missing:
            raise header_error(file, f"header lacks column(s) {', '.join(missing)}; it has "
                                     f"{shown(', '.join(map(str, head.columns))) or 'none'}")
        reader.header = [str(c) for c in head.columns]
        reader.short_at, reader.short_fields = short_rows(data, len(reader.header))
        for chunk in pd.read_csv(io.BytesIO(data), dtype=str, keep_default_na=False,
                                 na_filter=False, skipinitialspace=True, chunksize=CHUNK_ROWS):
            reader.add(chunk)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError,
            ValueError, OverflowError) as exc:
        raise header_error(file, f"cannot be parsed as CSV ({shown(exc)})") from exc
    return reader.table()


class _Reader:
    """Accumulates the valid rows of successive chunks of one CSV file."""

    def __init__(self, file: str, required: tuple[str, ...], optional: tuple[str, ...],
                 text_columns: tuple[str, ...], time: str, strict: bool,
                 negative_is_missing: tuple[str, ...]) -> None:
        self.file, self.required, self.optional = file, required, optional
        self.text_columns, self.time, self.strict = text_columns, time, strict
        self.negative_is_missing = negative_is_missing
        self.severity: Severity = "error" if strict else "warning"
        self.problems: list[Problem] = []
        self.reported: dict[tuple[str, str], int] = {}
        self.rows = 0
        self.skipped = 0
        self.damaged_values = 0
        self.t_ns: list[NDArray[np.int64]] = []
        self.line: list[NDArray[np.int64]] = []
        self.columns: dict[str, list[NDArray[np.float64]]] = {
            c: [] for c in (*required, *optional)}
        self.text: dict[str, list[NDArray[np.object_]]] = {c: [] for c in text_columns}
        self.header: list[str] = []
        self.short_at = np.zeros(0, dtype=np.int64)  # data rows (0-based) with too few fields
        self.short_fields = np.zeros(0, dtype=np.int64)  # and how many fields each has

    def add(self, df: pd.DataFrame) -> None:
        n = len(df)
        cut = self._short(n)  # rows lacking a required value: dropped, reported once
        raw_t = df[self.time]
        bad = ~integer_cells(raw_t)
        self._report(bad & ~cut, raw_t, self.time, "csv.bad_value",
                     "is not an integer timestamp")
        bad |= cut
        values_of: dict[str, NDArray[np.float64]] = {}
        for name in (*self.required, *self.optional):
            if name not in df.columns:
                values_of[name] = np.full(n, np.nan)
                continue
            raw = df[name]
            values = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=np.float64)
            empty = (raw == "").to_numpy(dtype=bool)
            literal_nan = (raw.str.lower() == "nan").to_numpy(dtype=bool)
            not_number = np.isnan(values) & ~empty & ~literal_nan
            non_finite = ~np.isfinite(values) & ~empty & ~not_number
            required_gap = empty if name in self.required else np.zeros(n, dtype=bool)
            as_missing = not self.strict and name not in self.required
            after = "; read as missing" if as_missing else ""
            self._report((not_number | required_gap) & ~cut, raw, name, "csv.bad_value",
                         "is not a number" + after)
            self._report(non_finite, raw, name, "csv.non_finite", "is NaN or infinite" + after)
            damaged = not_number | non_finite
            if not as_missing:
                bad |= damaged | required_gap
            else:  # a phone log's damaged optional value: read as missing, counted, warned
                values = np.where(damaged, np.nan, values)
                self.damaged_values += int(damaged.sum())
            if name in self.negative_is_missing:
                values = np.where(values < 0, np.nan, values)
            values_of[name] = values
        keep = ~bad
        self.t_ns.append(raw_t[keep].to_numpy(dtype=str).astype(np.int64) if keep.any()
                         else np.zeros(0, dtype=np.int64))
        self.line.append(np.flatnonzero(keep).astype(np.int64) + self.rows + 2)
        for name, values in values_of.items():
            self.columns[name].append(values[keep])
        for name in self.text_columns:  # Python strings: never widened to the longest cell
            self.text[name].append(df[name][keep].to_numpy(dtype=object))
        self.skipped += int(bad.sum())
        self.rows += n

    def _short(self, n: int) -> NDArray[np.bool_]:
        """Report this chunk's short rows; which of them lack a required value."""
        cut = np.zeros(n, dtype=bool)
        lo, hi = np.searchsorted(self.short_at, (self.rows, self.rows + n))
        needed = {self.time, *self.required, *self.text_columns}
        for at, fields in zip(self.short_at[lo:hi].tolist(), self.short_fields[lo:hi].tolist(),
                              strict=True):
            absent = self.header[fields:]
            lacking = [c for c in absent if c in needed]
            cut[at - self.rows] = bool(lacking)
            done = self.reported.get(("", "csv.short_row"), 0)
            self.reported[("", "csv.short_row")] = done + 1
            if done >= MAX_ROW_PROBLEMS:
                continue
            listed = quoted(", ".join(lacking or absent))
            what = (f"lacks required {listed}; row skipped" if lacking
                    else f"lacks optional {listed}; read as empty")
            self.problems.append(Problem(
                "csv.short_row", f"row has {fields} of {len(self.header)} fields: {what}",
                file=self.file, row=at + 2, severity=self.severity if lacking else "warning",
                hint="write every column of the header in every row (an unknown optional "
                     "value as an empty cell: ,,); a cut-off line means the export was "
                     "interrupted"))
        return cut

    def _report(self, mask: NDArray[np.bool_], raw: pd.Series, column: str, code: str,
                what: str) -> None:
        done = self.reported.get((column, code), 0)
        for i in np.flatnonzero(mask)[:max(0, MAX_ROW_PROBLEMS - done)]:
            self.problems.append(Problem(
                code, f"column {quoted(column)} value {quoted(raw.iloc[i])} {what}",
                file=self.file, row=self.rows + int(i) + 2, severity=self.severity,
                hint="write a finite number in every required column; "
                     "leave optional ones empty when unknown"))
        self.reported[(column, code)] = done + int(mask.sum())

    def table(self) -> Table:
        def cat(parts: list[Any], dtype: Any) -> Any:
            return np.concatenate(parts) if parts else np.zeros(0, dtype=dtype)
        return Table(
            t_ns=cat(self.t_ns, np.int64),
            columns={k: cat(v, np.float64) for k, v in self.columns.items()},
            text={k: cat(v, object) for k, v in self.text.items()},
            line=cat(self.line, np.int64),
            skipped=self.skipped,
            problems=self.problems,
            damaged_values=self.damaged_values,
        )


def integer_cells(raw: pd.Series) -> NDArray[np.bool_]:
    """Which cells are a non-negative integer that fits int64, written in ASCII digits
    (``str.isdigit`` would also take Arabic-Indic or superscript digits). Vectorised: cells
    longer than 19 characters are refused first, the rest compared as code points."""
    length = raw.str.len().to_numpy(dtype=np.int64)
    short = np.where(length <= 19, raw.to_numpy(dtype=object), "")
    cells = short.astype("<U19")
    codes = cells.view(np.uint32).reshape(len(cells), 19)
    digits = (((codes >= 48) & (codes <= 57)) | (codes == 0)).all(axis=1) & (length >= 1)
    fits = (length < 19) | (cells <= INT64_MAX)
    return np.asarray(digits & fits & (length <= 19), dtype=bool)


def short_rows(data: bytes, n_columns: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The data rows (0-based, blank lines not counted, as the parser counts them) with fewer
    than ``n_columns`` fields, and their field counts.

    Without quotes, a file whose commas number ``n_columns - 1`` per line has no short row (a
    row with more fields than the header is a parse error, so the totals cannot balance): a
    few ``bytes.count`` calls. Otherwise every line's fields are counted with :mod:`csv`."""
    ends = data.count(b"\n") + data.count(b"\r") - data.count(b"\r\n")
    lines = ends + (0 if data.endswith((b"\n", b"\r")) else 1)
    if b'"' not in data and data.count(b",") == (n_columns - 1) * lines:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    rows = csv.reader(io.TextIOWrapper(io.BytesIO(data), encoding="utf-8", newline=""))
    next(rows, None)  # the header
    at: list[int] = []
    fields: list[int] = []
    i = 0
    for row in rows:
        if not row:  # a blank line: the parser skips it too
            continue
        if len(row) < n_columns:
            at.append(i)
            fields.append(len(row))
        i += 1
    return np.asarray(at, dtype=np.int64), np.asarray(fields, dtype=np.int64)


def header_error(file: str, message: str) -> BundleError:
    return BundleError(Problem("csv.bad_header", message, file=file, row=1,
                               hint="see docs/bundle-format.md for each file's columns"))
