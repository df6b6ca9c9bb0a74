"""Upload benchmark: a large tus upload through a real ``hdmap serve`` process, to the local
blob directory and to S3 (moto's server on loopback), with the server's resident memory
sampled all along; then the time from an upload's completion to its job starting, with real
workers, on the embedded broker (SQLite) and on Redis.

    .venv/bin/python scripts/bench_upload.py [--mb 1024] [--s3-mb 1024] [--jobs 20] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import threading
import time
import zipfile
from datetime import datetime
from pathlib import Path
from typing import Any

import httpx

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.conftest import EXAMPLE  # noqa: E402
from tests.integration.stack import moto_server, stack  # noqa: E402

from hdmap.client import Uploader  # noqa: E402


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


class Sampler:
    def __init__(self, pid: int) -> None:
        self.pid, self.peak, self.base = pid, 0.0, rss_mb(pid)
        self._stop = threading.Event()
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self) -> None:
        while not self._stop.wait(0.05):
            self.peak = max(self.peak, rss_mb(self.pid))

    def stop(self) -> dict[str, float]:
        self._stop.set()
        return {"rss_before_mb": round(self.base, 1), "rss_peak_mb": round(self.peak, 1),
                "rss_growth_mb": round(self.peak - self.base, 1)}


def big_bundle(out: Path, mb: int, session_id: str) -> Path:
    """The example bundle plus ``mb`` MiB of random bytes (stored, not compressed)."""
    z = out / f"{session_id}.zip"
    m = json.loads((EXAMPLE / "manifest.json").read_text())
    m["session_id"] = session_id
    with zipfile.ZipFile(z, "w", zipfile.ZIP_STORED) as zf:
        for f in sorted(EXAMPLE.rglob("*")):
            if f.is_file() and f.name != "manifest.json":
                zf.write(f, f.relative_to(EXAMPLE).as_posix())
        zf.writestr("manifest.json", json.dumps(m))
        with zf.open("padding.bin", "w", force_zip64=True) as dst:
            block = os.urandom(1 << 20)
            for i in range(mb):
                dst.write(block[i % 7:] + block[:i % 7])
    return z


def upload_run(s: Any, path: Path) -> dict[str, Any]:
    assert s.api is not None
    sampler = Sampler(s.api.pid)
    t0 = time.perf_counter()
    res = Uploader(s.url, s.key("device", "bench"), chunk_bytes=8 << 20).upload(path)
    dt = time.perf_counter() - t0
    mem = sampler.stop()
    size = path.stat().st_size
    return {"bytes": size, "seconds": round(dt, 2), "mb_per_s": round(size / 2**20 / dt, 1),
            **mem, "job_id": res["job_id"]}


def latency_run(s: Any, n: int, tmp: Path) -> dict[str, Any]:
    """n small bundles one-shot, one after another (each waits for the previous job to end,
    so this is latency, not queueing): the job's claim time minus its creation time."""
    key = s.key("device", "lat")
    waits = []
    for i in range(-1, n):  # job -1 warms the worker up (its start-up is not latency)
        sid = f"00000000-0000-4000-8000-{i + 1:012d}"
        d = tmp / f"lat-{i}"
        shutil.copytree(EXAMPLE, d)
        m = json.loads((d / "manifest.json").read_text())
        m["session_id"] = sid
        (d / "manifest.json").write_text(json.dumps(m))
        z = Path(shutil.make_archive(str(tmp / sid), "zip", d))
        r = httpx.post(f"{s.url}/v1/bundles", params={"session_id": sid},
                       content=z.read_bytes(), headers={"Authorization": f"Bearer {key}"},
                       timeout=60)
        r.raise_for_status()
        job = s.wait_job(r.json()["job_id"], 300)
        started = job["timings"].get("validating", {}).get("started_at")
        if started and i >= 0:
            created = datetime.fromisoformat(job["created_at"].replace("Z", "+00:00"))
            waits.append((datetime.fromisoformat(started) - created).total_seconds())
    waits.sort()
    return {"jobs": len(waits), "p50_s": round(statistics.median(waits), 3),
            "p95_s": round(waits[min(len(waits) - 1, int(0.95 * len(waits)))], 3),
            "max_s": round(waits[-1], 3), "all_s": [round(w, 3) for w in waits]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--mb", type=int, default=1024, help="MiB to upload to the local store")
    ap.add_argument("--s3-mb", type=int, default=1024, help="MiB to upload to S3 (moto)")
    ap.add_argument("--jobs", type=int, default=20, help="jobs for the latency runs")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--latency-only", action="store_true", help="skip the large uploads")
    a = ap.parse_args()
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="bench-upload-", dir="/var/tmp") as t:
        tmp = Path(t)
        os.environ["HDMAP_CLIENT_STATE"] = str(tmp / "client")
        if not a.latency_only:
            big = big_bundle(tmp, a.mb, "0b000000-0000-4000-8000-000000000001")
            with stack(tmp / "local", workers=0) as s:
                out["local"] = upload_run(s, big)
            with moto_server() as s3, stack(tmp / "s3", {
                    "HDMAP_S3_ENDPOINT_URL": s3, "HDMAP_S3_BUCKET": "bench",
                    "AWS_ACCESS_KEY_ID": "x", "AWS_SECRET_ACCESS_KEY": "x"}, workers=0) as s:
                small = big if a.s3_mb == a.mb else big_bundle(
                    tmp, a.s3_mb, "0b000000-0000-4000-8000-000000000002")
                out["s3"] = upload_run(s, small)
            big.unlink()
        with stack(tmp / "lat-embedded", workers=1) as s:
            out["start_latency_embedded"] = latency_run(s, a.jobs, tmp / "e")
        (tmp / "r").mkdir()
        with stack(tmp / "lat-redis", {"HDMAP_REDIS_URL": "redis://127.0.0.1:6379/11"},
                   workers=1) as s:
            out["start_latency_redis"] = latency_run(s, a.jobs, tmp / "r")
    if a.json:
        print(json.dumps(out, indent=2))
        return
    for k in [k for k in ("local", "s3") if k in out]:
        r = out[k]
        print(f"{k:6} {r['bytes'] / 2**20:8.0f} MiB in {r['seconds']:7.1f} s = "
              f"{r['mb_per_s']:6.1f} MiB/s; server RSS {r['rss_before_mb']:.0f} -> "
              f"{r['rss_peak_mb']:.0f} MB (+{r['rss_growth_mb']:.0f} MB)")
    for k in ("start_latency_embedded", "start_latency_redis"):
        r = out[k]
        print(f"{k}: {r['jobs']} jobs, completion -> job start p50 {r['p50_s']} s, "
              f"p95 {r['p95_s']} s, max {r['max_s']} s")


if __name__ == "__main__":
    main()
