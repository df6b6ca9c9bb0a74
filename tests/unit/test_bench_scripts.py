"""The benchmark scripts run (small sizes) and print the JSON keys the docs rely on.
Figures are not asserted here: speed is measured by the scripts, not by timed tests."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parents[2] / "scripts"


@pytest.mark.parametrize(("script", "args", "keys"), [
    ("bench_geometry.py", ["--points", "20000", "--loop-points", "200", "--repeats", "1"],
     {"points_per_s", "ratio_vs_loop"}),
    ("bench_matching.py", ["--map", "20000", "--obs", "2000"],
     {"seconds", "growth_ratio", "speedup_vs_bruteforce"}),
    ("bench_delete_rule.py", ["--sessions", "8"], {"rows"}),
    ("bench_apply.py", ["--sessions", "3", "--duration", "10"], {"rows", "setup"}),
    ("bench_import.py", ["--minutes", "0.5"], {"telemetry_read_s", "bytes_read", "frames"}),
    ("bench_import.py", ["--minutes", "0.5", "--source", "blackvue"], {"telemetry_read_s"}),
    ("bench_import.py", ["--minutes", "0.5", "--source", "nmea"], {"telemetry_read_s"}),
    ("bench_ort_levels.py", ["--runs", "1", "--threads", "2"], {"default", "models"}),
    ("bench_render.py", ["--frames", "5", "--width", "160", "--height", "90"],
     {"fps_min", "fps_day_clear", "fps_night_rain"}),
])
def test_bench_script_json(script: str, args: list[str], keys: set[str]) -> None:
    r = subprocess.run([sys.executable, str(SCRIPTS / script), *args, "--json"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert keys <= set(json.loads(r.stdout))


def test_profile_apply_prints_functions_and_statements(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, str(SCRIPTS / "profile_apply.py"), "--at", "2",
                        "--measure", "1", "--sessions", "3", "--duration", "10", "--work",
                        str(tmp_path), "--top", "40"], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert "apply_incremental" in r.stdout  # the profile of the applies
    statements = r.stdout.split("SQL statements over applies 14-14:")[1]
    assert "INSERT INTO map_changes" in statements and "ms an apply" in statements


def test_bench_apply_fitted_growth_reads_a_known_line_through_noise() -> None:
    import numpy as np

    sys.path.insert(0, str(SCRIPTS))
    from bench_apply import fitted_growth

    k = np.arange(1, 1001, dtype=np.float64)
    line = 0.040 + 0.020 * (k - 100) / 900  # 40 ms at the 100th, 60 ms at the 1,000th
    assert fitted_growth(list(line), 100) == 1.5
    rng = np.random.default_rng(7)  # a tenth of the applies three times slower (the machine)
    spiky = line * np.where(rng.random(1000) < 0.1, 3.0, 1.0)
    assert abs(fitted_growth(list(spiky), 100) - 1.5) < 0.05
    assert fitted_growth([0.05] * 1000, 100) == 1.0
