"""The API's memory stays bounded whatever a zip member claims (issue 29): the hostile probe
of ``scripts/bench_zipbomb.py`` against a real ``hdmap serve``, one-shot and tus. Before the
streamed inflation, the manifest that declares 600 bytes and inflates to 1 GiB grew the
server's peak by 2,051 MB, and 1,024 entries of 1 MB of zeros were queued (201 / 204)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from tests.integration.stack import REPO

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]


def test_zip_bombs_are_refused_with_the_api_peak_rss_growing_under_100_mb(
        tmp_path: Path) -> None:
    spec = importlib.util.spec_from_file_location("bench_zipbomb",
                                                  REPO / "scripts" / "bench_zipbomb.py")
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    rows = bench.run(tmp_path)
    assert {(r["case"], r["path"]) for r in rows} == {
        (c, p) for c in ("manifest_declares_600_b_inflates_to_1_gib",
                         "1024_entries_of_1_mb_zeros") for p in ("oneshot", "tus")}
    for r in rows:
        assert (r["status"], r["code"]) == (422, r["expected"]), r
        assert r["growth_mb"] <= 100, r
