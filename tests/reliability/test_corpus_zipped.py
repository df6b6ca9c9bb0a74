"""The directory cases of the corpus keep their codes when zipped (as an upload sends them):
what the API will be fed is what ``hdmap validate`` was checked on. In-process, fast."""

from __future__ import annotations

from pathlib import Path

from hdmap.bundle.validate import validate
from tests.reliability.corpus import make_accepted, make_corpus, zip_dir


def test_zipped_directory_cases_keep_their_codes(tmp_path: Path) -> None:
    cases = make_corpus(tmp_path / "bad")
    zips = tmp_path / "zips"
    zips.mkdir()
    failures = {}
    checked = 0
    for c in cases:
        if not c.upload or not c.path.is_dir():
            continue
        report, _ = validate(zip_dir(c.path, zips / f"{c.name}.zip"))
        codes = [p.code for p in report.problems]
        checked += 1
        if report.ok or c.expected_code not in codes:
            failures[c.name] = codes
    assert checked >= 100 and not failures, failures


def test_zipped_accepted_cases_pass(tmp_path: Path) -> None:
    for c in make_accepted(tmp_path / "good"):
        if c.upload and c.path.is_dir():
            report, _ = validate(zip_dir(c.path, tmp_path / f"{c.name}.zip"))
            assert report.ok, (c.name, [str(p) for p in report.problems])
