"""Every malformed bundle and log of the corpus through ``hdmap validate PATH --json``.

Each case runs as its own process (forked from a runner that imported the CLI once, see
``runner.py``), and a handful run through the installed ``hdmap`` executable itself. Each must
exit 1 with its stable code among the problems, print no traceback and no raw escape code,
finish under a minute and stay under 1 GB of peak RSS. The inputs that must be accepted
(mixed line endings, a UTF-8 BOM, a damaged optional value in a phone log) exit 0.
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import pytest

from tests.reliability.corpus import Case, make_accepted, make_corpus
from tests.reliability.runner import Result, run_real_cli

pytestmark = pytest.mark.timeout(900)  # the whole corpus runs in the first test's fixture

REPO = Path(__file__).resolve().parents[2]
MAX_S = 60.0
MAX_RSS_MB = 1024.0
#: cases that also go through the installed ``hdmap`` executable (the riskiest classes)
REAL_CLI = ("fifo_path", "one_line_csv_8mb", "png_decodes_to_24000x24000",
            "manifest_nested_10000_deep", "zip_100000_members")
#: cases whose human-readable output (``validate`` without --json, ``inspect``) is checked too
ESCAPES = ("escape_codes_in_value", "escape_codes_in_file_name", "header_echo_capped",
           "zip_escape_codes_in_name")
TEXT_MODE = (*ESCAPES, "non_utf8_file_name", "two_thousand_unknown_files")


@pytest.fixture(scope="module")
def corpus(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[Case], list[Case]]:
    root = tmp_path_factory.mktemp("corpus")
    return make_corpus(root / "bad"), make_accepted(root / "good")


def _run_all(cases: list[Case], tmp: Path) -> list[Result]:
    spec = tmp / "cases.json"
    runs = [{"name": c.name, "path": str(c.path)} for c in cases]
    runs += [{"name": f"{c.name}:{cmd}", "path": str(c.path), "args": [cmd, str(c.path)]}
             for c in cases if c.name in TEXT_MODE for cmd in ("validate", "inspect")]
    spec.write_text(json.dumps(runs))
    r = subprocess.run([sys.executable, "-m", "tests.reliability.runner", str(spec)],
                       cwd=REPO, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return [Result(**d) for d in json.loads(r.stdout)]


@pytest.fixture(scope="module")
def results(corpus: tuple[list[Case], list[Case]],
            tmp_path_factory: pytest.TempPathFactory) -> dict[str, Result]:
    bad, good = corpus
    done = _run_all(bad + good, tmp_path_factory.mktemp("runs"))
    return {r.name: r for r in done}


def _faults(case: Case, r: Result, must_fail: bool) -> list[str]:
    out = []
    if r.timed_out or r.wall_s > MAX_S:
        out.append(f"took {r.wall_s} s")
    if r.max_rss_mb > MAX_RSS_MB:
        out.append(f"peak RSS {r.max_rss_mb} MB")
    if r.traceback:
        out.append("printed a traceback: " + (r.stderr_tail or r.stdout_tail)[-600:])
    if r.raw_escape:
        out.append("printed a raw escape code")
    if r.longest_message > 2000:
        out.append(f"a message of {r.longest_message} characters")
    if len(r.codes) > 400:
        out.append(f"{len(r.codes)} problems listed (capped at 50 per code)")
    if r.rc != (1 if must_fail else 0):
        out.append(f"exit {r.rc}; problems {r.codes}; {r.stderr_tail[-300:]}")
    if case.expected_code and case.expected_code not in r.codes:
        out.append(f"{case.expected_code} not among {r.codes}")
    return out


def test_corpus_is_big_and_covers_every_class(corpus: tuple[list[Case], list[Case]]) -> None:
    bad, _ = corpus
    assert len(bad) >= 60
    kinds = {c.kind for c in bad}
    assert {"files", "encoding", "json", "csv", "time", "units", "images", "video", "zip",
            "gnsslogger", "sensorlogger", "escapes"} <= kinds
    codes = {c.expected_code for c in bad}
    documented = (REPO / "docs" / "bundle-format.md").read_text()
    for code in codes:  # every expected code is in the codes table
        stream_form = "<stream>." + code.split(".", 1)[1]
        assert f"`{code}`" in documented or f"`{stream_form}`" in documented, code


def test_every_bad_input_is_refused_with_its_code(corpus: tuple[list[Case], list[Case]],
                                                 results: dict[str, Result]) -> None:
    bad, _ = corpus
    failures = {c.name: f for c in bad if (f := _faults(c, results[c.name], must_fail=True))}
    assert not failures, json.dumps(failures, indent=1)
    worst_s = max(results[c.name].wall_s for c in bad)
    worst_mb = max(results[c.name].max_rss_mb for c in bad)
    print(f"\n{len(bad)} bad inputs: max {worst_s:.2f} s, max peak RSS {worst_mb:.0f} MB")


def test_accepted_inputs_pass_with_their_warnings(corpus: tuple[list[Case], list[Case]],
                                                 results: dict[str, Result]) -> None:
    _, good = corpus
    failures = {c.name: f for c in good if (f := _faults(c, results[c.name], must_fail=False))}
    assert not failures, json.dumps(failures, indent=1)


@pytest.mark.parametrize("name", REAL_CLI)
def test_real_executable(name: str, corpus: tuple[list[Case], list[Case]]) -> None:
    case = next(c for c in corpus[0] if c.name == name)
    r = run_real_cli(name, ["validate", str(case.path), "--json"])
    assert not _faults(case, r, must_fail=True), asdict(r)


def test_escape_codes_never_reach_the_terminal(results: dict[str, Result]) -> None:
    """The human-readable report (rich) escapes them too, and `inspect` as well."""
    for name in TEXT_MODE:
        for cmd in ("validate", "inspect"):
            r = results[f"{name}:{cmd}"]
            assert r.rc in (0, 1) and not r.raw_escape and not r.traceback, asdict(r)
    for name in ESCAPES:
        shown = results[f"{name}:validate"].stdout_tail + results[f"{name}:validate"].stderr_tail
        assert "\\x1b" in shown, shown
