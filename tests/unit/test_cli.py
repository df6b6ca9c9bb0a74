"""The ``hdmap`` command as a user runs it (a real subprocess)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers import edit_csv

HDMAP = [sys.executable, "-m", "hdmap"]


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*HDMAP, *args], capture_output=True, text=True, timeout=120)


def test_inspect_pixel6_json(real_data: Path) -> None:
    r = run("inspect", str(real_data / "gnsslogger" / "pixel6.txt"), "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["streams"]["gnss"]["rows"] == 243
    assert sum(out["streams"]["gnss"]["providers"].values()) == 243
    assert out["streams"]["orientation"]["rows"] == 10
    for s in out["streams"].values():
        assert {"rows", "skipped", "t_start_ns", "t_end_ns"} <= set(s)
        assert s["t_start_ns"] <= s["t_end_ns"]


def test_inspect_all_sensors_json(real_data: Path) -> None:
    r = run("inspect", str(real_data / "gnsslogger" / "all_sensors.txt"), "--json")
    out = json.loads(r.stdout)
    assert out["streams"] and all(s["rows"] == 1 for s in out["streams"].values())


def test_inspect_table(bundle: Path) -> None:
    r = run("inspect", str(bundle))
    assert r.returncode == 0 and "gnss" in r.stdout and "frames" in r.stdout


def test_validate_ok_and_summary(bundle: Path) -> None:
    r = run("validate", str(bundle), "--json")
    assert r.returncode == 0, r.stdout
    out = json.loads(r.stdout)
    assert out["ok"] is True
    s = out["summary"]
    assert s["frames"] == 15 and s["frame_rate_hz"] == 5.0 and s["gnss_fixes"] == 61
    assert s["median_h_acc_m"] == 3.5 and s["orientation_rows"] == 151 and s["gnss_gaps"] == 0


def test_validate_bad_exit_1_lists_codes(bundle: Path) -> None:
    edit_csv(bundle / "gnss.csv", 6, "t_ns", "1780000000100000000")
    r = run("validate", str(bundle))
    assert r.returncode == 1
    assert "gnss.non_monotonic_time" in r.stdout and "gnss.csv:8" in r.stdout


def test_validate_missing_path_exit_1(tmp_path: Path) -> None:
    r = run("validate", str(tmp_path / "nothing"), "--json")
    assert r.returncode == 1 and json.loads(r.stdout)["problems"][0]["code"] == "bundle.not_found"


def test_poses_json(bundle: Path) -> None:
    r = run("poses", str(bundle), "--json", "--limit", "2")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["usable"] == 15 and len(out["poses"]) == 2
    assert abs(out["poses"][0]["heading_deg"] - 90.0) < 1e-6  # camera looks due east


def test_poses_are_the_pipelines_levelled_poses(bundle: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    """``hdmap poses`` prints the poses perception uses (levelled, the settings' options),
    not a second, unlevelled computation."""
    import numpy as np

    from hdmap.bundle.validate import read_session
    from hdmap.geo.level import LevelOptions
    from hdmap.pipeline.run import PipelineOptions, session_poses

    for k in [k for k in __import__("os").environ if k.startswith("HDMAP_")]:
        monkeypatch.delenv(k)
    out = json.loads(run("poses", str(bundle), "--json", "--limit", "100").stdout)
    fp = session_poses(read_session(bundle))
    assert PipelineOptions().level == LevelOptions()  # the default levels
    fwd = fp.ned_from_camera[:, :, 2]
    heading = (np.degrees(np.arctan2(fwd[:, 1], fwd[:, 0])) + 360.0) % 360.0
    np.testing.assert_allclose([p["heading_deg"] for p in out["poses"]],
                               heading[:len(out["poses"])], atol=1e-9)
    np.testing.assert_allclose([p["lat_deg"] for p in out["poses"]],
                               fp.position_llh[:len(out["poses"]), 0], atol=1e-12)
