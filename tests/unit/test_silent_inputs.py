"""Inputs once accepted without a word (issue 29): a CSV row missing its trailing fields, a
JPEG whose entropy-coded data is damaged, a Sensor Logger export without orientation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hdmap.bundle.csvtable import read_table, short_rows
from hdmap.bundle.images import check_jpeg_data
from hdmap.bundle.validate import validate
from hdmap.errors import BundleError
from tests.reliability.corpus import (
    _example_image,
    _jpeg,
    _scan_data_start,
    sensorlogger_bundle,
    write_sensorlogger,
)


def test_short_row_lacking_a_required_value_is_an_error_and_dropped() -> None:
    t = read_table(b"t_ns,lat,lon,v\n1,2,3,4\n5,6\n7,8,9,10\n", "g.csv", ("lat", "lon"), ("v",))
    assert t.line.tolist() == [2, 4] and t.skipped == 1
    [p] = t.problems  # one problem, not a csv.bad_value for the empty cell as well
    assert (p.code, p.severity, p.row) == ("csv.short_row", "error", 3)
    assert "lon" in p.message and "2 of 4" in p.message


def test_short_row_lacking_optional_values_is_kept_with_a_warning() -> None:
    t = read_table(b"t_ns,lat,v,w\n1,2,3,4\n5,6\n", "g.csv", ("lat",), ("v", "w"))
    assert t.line.tolist() == [2, 3]
    assert np.isnan(t.columns["v"][1]) and np.isnan(t.columns["w"][1])
    [p] = t.problems
    assert (p.code, p.severity) == ("csv.short_row", "warning") and "v, w" in p.message


def test_phone_log_short_row_lacking_a_required_value_is_a_warning() -> None:
    t = read_table(b"time,x,y\n1,2,3\n5\n", "A.csv", ("x", "y"), time="time", strict=False)
    assert [(p.code, p.severity) for p in t.problems] == [("csv.short_row", "warning")]
    assert t.skipped == 1


@pytest.mark.parametrize("data", [b"a,b,c\n1,2,3\n4,5,6\n", b"a,b,c\r\n1,2,3\r\n4,5,",
                                  b"a,b,c\n1,2,3\n\n4,5,6\n"])
def test_full_rows_are_not_short(data: bytes) -> None:
    assert short_rows(data, 3)[0].size == 0


def test_short_rows_counts_quotes_blank_lines_and_cr_endings() -> None:
    at, fields = short_rows(b'a,b,c\r1,"x,y",3\r\r4,5\r6,7,8', 3)
    assert at.tolist() == [1] and fields.tolist() == [2]  # the blank line is not a row


def _damaged() -> bytes:
    jpg = _jpeg(_example_image())
    mid = (_scan_data_start(jpg) + len(jpg)) // 2
    return jpg[:mid] + bytes(200) + jpg[mid + 200:]


def test_damaged_jpeg_scan_data_is_refused_and_a_sound_one_passes() -> None:
    check_jpeg_data(_jpeg(_example_image()), "f.jpg", 2)
    with pytest.raises(BundleError) as exc:
        check_jpeg_data(_damaged(), "f.jpg", 2)
    [p] = exc.value.problems
    assert (p.code, p.file, p.row) == ("frames.unreadable_image", "f.jpg", 2)
    assert "damaged" in p.message


def test_bare_sensorlogger_export_without_orientation(tmp_path: Path) -> None:
    root = write_sensorlogger(tmp_path / "sl")
    assert validate(root)[0].ok
    (root / "Orientation.csv").unlink()
    report, _ = validate(root)
    assert not report.ok
    assert [(p.code, p.file) for p in report.problems] == [("bundle.missing_file",
                                                            "Orientation.csv")]


def test_sensorlogger_bundle_without_orientation(tmp_path: Path) -> None:
    b = sensorlogger_bundle(tmp_path / "b")
    assert validate(b)[0].ok, validate(b)[0].problems
    (b / "export" / "Orientation.csv").unlink()
    report, _ = validate(b)
    assert [p.code for p in report.problems if p.severity == "error"] == ["bundle.missing_file"]
