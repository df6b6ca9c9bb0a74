"""``hdmap demo`` as a user runs it (the fast oracle variant: the same service, uploads, jobs
and API reads, without rendering): exit 0, a report with adds and deletes found and scored,
stage timings, plots and the viewer, and no process left behind."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.integration.stack import REPO

pytestmark = pytest.mark.integration


def _children_of_demo(out: Path) -> list[str]:
    ps = subprocess.run(["ps", "-eo", "pid,args"], capture_output=True, text=True).stdout
    return [line for line in ps.splitlines() if str(out) in line and "ps -eo" not in line]


def test_demo_finds_planted_changes_and_leaves_nothing_running(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    env = {k: v for k, v in os.environ.items() if not k.startswith("HDMAP_")}
    # the oracle at 5 fps: more keyframes per pass, so the visible rule counts more misses
    # (2 of the 4 removals found; at the default 3 fps 1 of 4: a thin margin for a test)
    r = subprocess.run([sys.executable, "-m", "hdmap", "demo", "--out", str(out),
                        "--perception", "oracle", "--fps", "5"], env=env, cwd=REPO,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    report = json.loads((out / "report.json").read_text())
    assert report["jobs"]["succeeded"] == report["jobs"]["total"] == 6
    assert report["found"]["adds"] >= 1 and report["found"]["deletes"] >= 1
    assert report["scores"]["add_precision"] == 1.0 and report["found"]["false_deletes"] == 0
    assert set(report["stage_seconds"]) == {"decode", "detect", "depth", "locate", "cluster",
                                            "match", "store"}
    assert report["real_time_factor"] > 0
    for name in ("map.png", "position_errors.png", "stages.png", "viewer.html"):
        assert (out / name).stat().st_size > 1000, name
    assert "changes found against the planted ones" in r.stdout
    assert max(len(line) for line in r.stdout.splitlines()) <= 80  # fits a terminal
    assert _children_of_demo(out) == []
