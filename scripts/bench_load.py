"""Load on loopback (issue 17, item 5), against real ``hdmap serve`` / ``hdmap worker``
processes (tests/integration/stack.py), every address 127.0.0.1, every loop bounded:

* ``uploads``: N concurrent tus uploads of M MB bundles (the example bundle plus a random
  padding member; 5 MiB PATCHes), a tenth of them cut mid-PATCH (the connection aborted) and
  resumed from ``HEAD``'s offset -> every upload completed with its session and job, every
  stored object's sha256 the bundle's; upload and PATCH latency p50 / p95; the API process's
  resident memory (sampled every 0.2 s, and its high-water mark).
* ``jobs``: N small jobs (the example bundle under new session ids, one-shot uploads) through
  Redis to W ``hdmap worker`` processes on PostGIS with a perception that detects nothing ->
  all succeeded; wall time, jobs per second, worker-seconds per job against the pipeline's
  own seconds (the difference is the service's overhead: claims, heartbeats, database,
  broker, blobs); deliveries per job.
* ``changes``: the analysts' ``/v1/collections/changes/items`` read by R concurrent readers
  (a map built by simulated drives with the oracle, on PostGIS) -> p50 / p95, requests/s.

    .venv/bin/python scripts/bench_load.py [--only uploads,jobs,changes] [--uploads 100]
        [--upload-mb 20] [--jobs 1000] [--workers 2] [--readers 50] [--requests 2000] [--json]
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import hashlib
import io
import json
import os
import shutil
import statistics
import sys
import tempfile
import threading
import time
import uuid
import zipfile
from contextlib import suppress
from datetime import datetime
from pathlib import Path
from typing import Any

import httpx

from hdmap.hashing import sha256_of

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.conftest import EXAMPLE  # noqa: E402
from tests.integration.conftest import ADMIN_URL  # noqa: E402
from tests.integration.stack import fresh_pg, stack  # noqa: E402
from tests.reliability.procs import own_redis, wait_children  # noqa: E402

PATCH = 5 << 20


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return round(s[min(len(s) - 1, int(q * len(s)))], 4) if s else float("nan")


def mem_kb(pid: int, field: str) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    return 0


class RssSampler:
    def __init__(self, pid: int) -> None:
        self.pid, self.samples = pid, [mem_kb(pid, "VmRSS")]
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.wait(0.2):
            self.samples.append(mem_kb(self.pid, "VmRSS"))

    def __enter__(self) -> RssSampler:
        self._t.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._t.join()


def bundle_zip(out: Path, session_id: str, padding: bytes | None = None) -> Path:
    """The example bundle as a zip under ``session_id`` (plus a padding member)."""
    with zipfile.ZipFile(out, "w", zipfile.ZIP_STORED) as z:
        for f in sorted(EXAMPLE.rglob("*")):
            if f.is_file():
                data = f.read_bytes()
                if f.name == "manifest.json":
                    m = json.loads(data)
                    m["session_id"] = session_id
                    data = json.dumps(m).encode()
                z.writestr(str(f.relative_to(EXAMPLE)), data)
        if padding is not None:
            z.writestr("padding.bin", padding)
    return out


def b64(s: str) -> str:
    return base64.b64encode(s.encode()).decode()


class Cut(Exception):  # noqa: N818 -- raised inside a request body to abort the connection
    pass


async def head_offset(c: httpx.AsyncClient, url: str) -> int:
    for attempt in range(5):
        try:
            head = await c.head(url, headers={"Tus-Resumable": "1.0.0"})
        except httpx.TransportError:
            if attempt == 4:
                raise
            await asyncio.sleep(0.5)
            continue
        assert head.status_code == 200, head.status_code
        return int(head.headers["Upload-Offset"])
    raise AssertionError("unreachable")


async def tus_one(c: httpx.AsyncClient, path: Path, sid: str, sha: str, cut: bool
                  ) -> dict[str, Any]:
    size = path.stat().st_size
    t0 = time.perf_counter()
    tus = {"Tus-Resumable": "1.0.0"}
    r = await c.post("/v1/uploads", headers={**tus, "Upload-Length": str(size),
                                             "Upload-Metadata": f"session_id {b64(sid)},"
                                             f"sha256 {b64(sha)}"})
    assert r.status_code == 201, r.text
    url = r.headers["Location"]
    patches: list[float] = []
    offset, cuts, resyncs, dropped, last = 0, 0, 0, 0, r
    with path.open("rb") as f:
        while offset < size:
            f.seek(offset)
            chunk = f.read(PATCH)
            h = {**tus, "Upload-Offset": str(offset),
                 "Content-Type": "application/offset+octet-stream"}
            if cut and cuts == 0 and offset >= PATCH:  # the link dies inside the 2nd PATCH

                async def dying(data: bytes = chunk) -> Any:
                    for i in range(0, len(data) // 2, 1 << 20):
                        yield data[i:i + (1 << 20)]
                        await asyncio.sleep(0.01)
                    raise Cut()

                cuts += 1
                with suppress(Cut, httpx.HTTPError):  # resumed from HEAD's offset below
                    await c.patch(url, content=dying(), headers=h)
                offset = await head_offset(c, url)
                continue
            tp = time.perf_counter()
            try:
                last = await c.patch(url, content=chunk, headers=h)
            except httpx.TransportError:
                # a dropped connection (a kept-alive one the server had closed, or a timeout
                # under load): resume from HEAD's offset, as a resumable client does
                if dropped >= 20:
                    raise
                dropped += 1
                await asyncio.sleep(0.5)
                offset = await head_offset(c, url)
                continue
            if last.status_code == 409 and resyncs < 50:
                # the server was still taking in the cut PATCH when HEAD answered (upload.busy
                # or offset_mismatch): ask again, as a tus client does
                resyncs += 1
                await asyncio.sleep(0.2)
                offset = await head_offset(c, url)
                continue
            patches.append(time.perf_counter() - tp)
            assert last.status_code == 204, (last.status_code, last.text)
            offset = int(last.headers["Upload-Offset"])
    return {"sid": sid, "sha": sha, "url": url, "seconds": time.perf_counter() - t0,
            "patches": patches, "cut": cuts, "resyncs": resyncs, "dropped": dropped,
            "job_id": last.headers.get("Hdmap-Job-Id")}


def bench_uploads(n: int, mb: int, root: Path) -> dict[str, Any]:
    src = root / "zips"
    src.mkdir()
    padding = os.urandom(mb << 20)
    files = []
    for i in range(n):
        sid = str(uuid.uuid4())
        z = bundle_zip(src / f"{i:03d}.zip", sid, padding)
        files.append((z, sid, sha256_of(z)))
    del padding
    with stack(root / "svc", workers=0) as s:
        assert s.api is not None
        key = s.key("device", "bench-phone")

        async def run() -> list[dict[str, Any]]:
            limits = httpx.Limits(max_connections=n, max_keepalive_connections=n)
            async with httpx.AsyncClient(base_url=s.url, timeout=600, limits=limits,
                                         headers={"Authorization": f"Bearer {key}"}) as c:
                return await asyncio.gather(*[
                    tus_one(c, z, sid, sha, cut=(i % 10 == 0))
                    for i, (z, sid, sha) in enumerate(files)])

        base_kb = mem_kb(s.api.pid, "VmRSS")
        t0 = time.perf_counter()
        with RssSampler(s.api.pid) as rss:
            results = asyncio.run(run())
        wall = time.perf_counter() - t0
        hwm = mem_kb(s.api.pid, "VmHWM")
        # none lost: every upload completed, a job for each, the stored bytes the bundle's
        lost = []
        with httpx.Client(base_url=s.url, headers={"Authorization": f"Bearer {key}"}) as c:
            for res in results:
                up = c.get("/v1/uploads/" + res["url"].rsplit("/", 1)[1]).json()
                stored = list((s.data_dir / "blobs" / "bundles" / res["sid"]).glob("*.zip"))
                if (up.get("state") != "completed" or not up.get("job_id")
                        or len(stored) != 1 or sha256_of(stored[0]) != res["sha"]):
                    lost.append(res["sid"])
        log = (s.data_dir / "api.log").read_text(errors="replace")
        if os.environ.get("BENCH_LOAD_LOGS"):
            shutil.copy(s.data_dir / "api.log", os.environ["BENCH_LOAD_LOGS"])
    secs = [r["seconds"] for r in results]
    patches = [p for r in results for p in r["patches"]]
    return {"uploads": n, "bundle_mb": round(files[0][0].stat().st_size / 2**20, 1),
            "cut_and_resumed": sum(r["cut"] for r in results), "lost": len(lost),
            "resyncs_after_409": sum(r["resyncs"] for r in results),
            "connections_dropped_and_resumed": sum(r["dropped"] for r in results),
            "wall_s": round(wall, 2), "mb_per_s": round(n * mb / wall, 1),
            "upload_s_p50": pct(secs, 0.5), "upload_s_p95": pct(secs, 0.95),
            "patch_s_p50": pct(patches, 0.5), "patch_s_p95": pct(patches, 0.95),
            "api_tracebacks": log.count("Traceback"),
            "api_rss_mb_before": round(base_kb / 1024, 1),
            "api_rss_mb_peak_sampled": round(max(rss.samples) / 1024, 1),
            "api_rss_mb_hwm": round(hwm / 1024, 1)}


def bench_jobs(n: int, workers: int, root: Path) -> dict[str, Any]:
    zips = [bundle_zip(root / f"job{i:04d}.zip", str(uuid.uuid4())) for i in range(n)]
    with own_redis() as redis, fresh_pg(ADMIN_URL) as pg:
        env = {"HDMAP_MAP_URL": pg, "HDMAP_REDIS_URL": redis.url,
               "HDMAP_PERCEPTION": "tests.reliability.plugins:no_perception",
               # the reaper resends what waited this long: above the backlog's wait
               "HDMAP_JOB_PUBLISH_GRACE_S": "900"}
        with stack(root / "svc", env, workers=workers) as s:
            for w in s.workers:
                wait_children(w.pid, 1)
            key = s.key("device", "bench-phone")
            t0 = time.perf_counter()
            ids = []
            with httpx.Client(base_url=s.url + "/v1", timeout=60,
                              headers={"Authorization": f"Bearer {key}"}) as c:
                for z in zips:
                    body = z.read_bytes()
                    r = c.post("/bundles", content=body, params={
                        "session_id": json.loads(zipfile.ZipFile(io.BytesIO(body)).read(
                            "manifest.json"))["session_id"],
                        "sha256": hashlib.sha256(body).hexdigest()})
                    assert r.status_code == 201, r.text
                    ids.append(r.json()["job_id"])
            submit_s = time.perf_counter() - t0
            jobs = [s.wait_job(j, timeout_s=3600) for j in ids]
            wall = time.perf_counter() - t0
            deliveries = sum(f.read_text(errors="replace").count("] received")
                             for f in s.data_dir.glob("worker-*.log"))
    ok = [j for j in jobs if j["state"] == "succeeded"]
    stage_s = [sum(j["timings"][k]["seconds"] for k in ("validating", "perceiving", "mapping")
                   if isinstance(j["timings"].get(k), dict) and "seconds" in j["timings"][k])
               for j in ok]
    pipeline_s = [sum(float(v) for v in j["timings"].get("pipeline_s", {}).values())
                  for j in ok]
    created = [datetime.fromisoformat(j["created_at"].replace("Z", "+00:00")) for j in ok]
    finished = [datetime.fromisoformat(j["finished_at"].replace("Z", "+00:00")) for j in ok]
    span = (max(finished) - min(created)).total_seconds()
    return {"jobs": n, "workers": workers, "succeeded": len(ok),
            "failed": {j["job_id"]: j["error"] for j in jobs if j["state"] != "succeeded"},
            "submit_s": round(submit_s, 2), "wall_s": round(wall, 2),
            "jobs_per_s": round(len(ok) / span, 2),
            "worker_s_per_job": round(span * workers / max(1, len(ok)), 3),
            "stage_s_mean": round(statistics.fmean(stage_s), 3),
            "pipeline_s_mean": round(statistics.fmean(pipeline_s), 3),
            "overhead_s_mean": round(statistics.fmean(stage_s) - statistics.fmean(pipeline_s),
                                     3),
            "deliveries_per_job": round(deliveries / n, 2)}


def build_changes_map(pg: str, root: Path, sessions: int) -> int:
    from hdmap.bundle.validate import read_session
    from hdmap.config import Settings
    from hdmap.lab.sim.session import SimOptions
    from hdmap.lab.sim.truth import map_objects
    from hdmap.lab.sim.world import WorldSpec
    from hdmap.lab.sim.write import simulate
    from hdmap.pipeline.run import map_perceived, perceive_session
    from hdmap.service.context import AppContext
    from hdmap.store.open import open_store

    res = simulate(root / "sim", SimOptions(sessions=sessions, seed=5, fps=4.0,
                                            duration_s=12.0, render=False, train_every=0),
                   WorldSpec(n_avenues=2, n_streets=2, block_ew_m=80.0, block_ns_m=60.0,
                             n_added=6, n_removed=6, seed=5))
    open_store(pg).import_objects(map_objects(root / "sim" / "truth" / "hdmap_before.geojson"))
    os.environ["HDMAP_SIM_DIR"] = str(root / "sim")
    ctx = AppContext(Settings.model_validate({"map_url": pg, "data_dir": root / "ctx",
                                              "perception": "hdmap.lab.demo:oracle_perception"}))
    for sess in res.sessions:
        s = read_session(res.bundle(sess), ctx.read_options)
        map_perceived(perceive_session(s, ctx.perception, ctx.pipeline_options),
                      ctx.map_store, ctx.pipeline_options)
    return len(res.sessions)


def bench_changes(readers: int, requests: int, root: Path) -> dict[str, Any]:
    with fresh_pg(ADMIN_URL) as pg:
        n_sessions = build_changes_map(pg, root, 12)
        with stack(root / "svc", {"HDMAP_MAP_URL": pg}, workers=0) as s:
            key = s.key("analyst")
            with httpx.Client(base_url=s.url, headers={"Authorization": f"Bearer {key}"}) as c:
                first = c.get("/v1/collections/changes/items", params={"limit": 100}).json()
            lat: list[float] = []
            codes: dict[int, int] = {}

            async def reader(c: httpx.AsyncClient, k: int) -> None:
                for _ in range(k):
                    t = time.perf_counter()
                    r = await c.get("/v1/collections/changes/items", params={"limit": 100})
                    lat.append(time.perf_counter() - t)
                    codes[r.status_code] = codes.get(r.status_code, 0) + 1

            async def run() -> None:
                limits = httpx.Limits(max_connections=readers)
                async with httpx.AsyncClient(base_url=s.url, timeout=120, limits=limits,
                                             headers={"Authorization": f"Bearer {key}"}) as c:
                    await asyncio.gather(*[reader(c, requests // readers)
                                           for _ in range(readers)])

            t0 = time.perf_counter()
            asyncio.run(run())
            wall = time.perf_counter() - t0
    return {"readers": readers, "requests": len(lat), "status": codes,
            "sessions_in_map": n_sessions, "changes_matched": first.get("numberMatched"),
            "features_per_page": first.get("numberReturned"), "wall_s": round(wall, 2),
            "requests_per_s": round(len(lat) / wall, 1),
            "latency_s_p50": pct(lat, 0.5), "latency_s_p95": pct(lat, 0.95)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", default="uploads,jobs,changes")
    ap.add_argument("--uploads", type=int, default=100)
    ap.add_argument("--upload-mb", type=int, default=20)
    ap.add_argument("--jobs", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--readers", type=int, default=50)
    ap.add_argument("--requests", type=int, default=2000)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    out: dict[str, Any] = {"cpus": os.cpu_count(),
                           "load_avg_at_start": [round(x, 1) for x in os.getloadavg()]}
    parts = a.only.split(",")
    with tempfile.TemporaryDirectory(prefix="hdmap-load-") as tmp:
        root = Path(tmp)
        if "uploads" in parts:
            (root / "u").mkdir()
            out["uploads"] = bench_uploads(a.uploads, a.upload_mb, root / "u")
            shutil.rmtree(root / "u", ignore_errors=True)
            print(json.dumps(out["uploads"]), file=sys.stderr)
        if "jobs" in parts:
            (root / "j").mkdir()
            out["jobs"] = bench_jobs(a.jobs, a.workers, root / "j")
            print(json.dumps(out["jobs"]), file=sys.stderr)
        if "changes" in parts:
            (root / "c").mkdir()
            out["changes"] = bench_changes(a.readers, a.requests, root / "c")
    print(json.dumps(out, indent=None if a.json else 2))


if __name__ == "__main__":
    main()
