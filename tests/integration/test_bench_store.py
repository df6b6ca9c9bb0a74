"""bench_store.py runs (small) against the real PostgreSQL and prints the documented keys."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "bench_store.py"


def test_bench_store_json() -> None:
    r = subprocess.run([sys.executable, str(SCRIPT), "--objects", "5000", "--fetches", "20",
                        "--json"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert {"fetch_p50_ms", "fetch_p95_ms", "import_objects_per_s"} <= set(out)
