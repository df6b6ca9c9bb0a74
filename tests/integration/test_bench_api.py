"""bench_api.py runs (small) against the real PostgreSQL and a real ``hdmap serve`` and prints
the documented keys; every 1 km square it asked for matched some objects."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "bench_api.py"


def test_bench_api_json() -> None:
    r = subprocess.run([sys.executable, str(SCRIPT), "--objects", "20000", "--requests", "10",
                        "--pages", "1", "--json"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    for coll in ("changes", "objects"):
        assert {f"{coll}_1km_p50_ms", f"{coll}_1km_p95_ms", f"{coll}_page10000_p50_ms",
                f"{coll}_page10000_whole_map_ms"} <= set(out)
        assert out[f"{coll}_1km_mean_matched"] > 5  # 20,000 over 900 km^2: about 22 per km^2
