"""``hdmap demo``: the whole service on the embedded default, end to end, on simulated drives.

It simulates a small Calgary block with planted changes, starts ``hdmap serve`` (the API
and its worker processes), imports the simulated HD map, uploads each drive through the API
with the reference tus client as soon as it is simulated, follows the jobs, reads the
changes back through the API (OGC API - Features), scores them against the planted ones and
writes ``report.json``, plots and ``viewer.html``. A tool for people and CI, like the
simulator it uses; the service itself never imports it.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hdmap.config import Settings
from hdmap.lab.bench.accuracy import score
from hdmap.mapping.types import MapObject
from hdmap.ports import Perception

RECORDING_STAGES = ("download", "validate", "poses", "decode", "detect", "depth", "perceive",
                    "locate", "cluster", "fetch", "align", "apply")
REPORT_STAGES = {"decode": ("download", "validate", "decode", "poses"), "detect": ("detect",),
                 "depth": ("depth",), "locate": ("locate", "perceive"),
                 "cluster": ("cluster",), "match": ("fetch", "align"), "store": ("apply",)}


@dataclass(frozen=True, slots=True)
class DemoOptions:
    out: Path
    sessions: int = 6
    seed: int = 1
    perception: str = "models"  # or "oracle"
    duration_s: float = 45.0
    fps: float = 3.0
    # the existence estimate: six drives are too few for the service's default "visible"
    # rule, which deletes after four misses (docs/benchmarks.md: with the learned models it
    # deletes none of the demo's planted removals, "evidence" 3 of 4 and nothing else)
    delete_rule: str = "evidence"
    models: Path | None = None  # model folders instead of the bundled ones


def oracle_perception(settings: Settings) -> Perception:
    """The ``HDMAP_PERCEPTION=hdmap.lab.demo:oracle_perception`` plug-in: the simulator's oracle
    for the simulation in ``HDMAP_SIM_DIR`` (for the fast demo and tests)."""
    from hdmap.lab.sim.oracle import OraclePerception
    from hdmap.lab.sim.truth import load_cameras, load_world

    sim = Path(os.environ["HDMAP_SIM_DIR"])
    return OraclePerception(load_world(sim), load_cameras(sim))


def service_env(opts: DemoOptions, data: Path, sim_dir: Path,
                base: Mapping[str, str]) -> dict[str, str]:
    """The demo service's environment: the caller's without any ``HDMAP_*`` (the demo runs
    on the embedded default whatever the shell has set), plus the demo's own settings; the
    model folder only through ``opts.models``."""
    env = {k: v for k, v in base.items() if not k.startswith("HDMAP_")}
    env |= {"HDMAP_DATA_DIR": str(data), "HDMAP_SIM_DIR": str(sim_dir),
            "HDMAP_LOG_LEVEL": "warning", "HDMAP_DELETE_RULE": opts.delete_rule,
            "HDMAP_EMBEDDED_WORKERS": "1", "HDMAP_REAPER_INTERVAL_S": "5"}
    if opts.perception == "oracle":
        env["HDMAP_PERCEPTION"] = "hdmap.lab.demo:oracle_perception"
    elif opts.models is not None:
        env["HDMAP_MODELS_DIR"] = str(opts.models)
    return env


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _Service:
    """``hdmap serve`` as a child process group (API + its workers), stopped for sure."""

    def __init__(self, data_dir: Path, env: dict[str, str]) -> None:
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = (data_dir / "service.log").open("ab")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "hdmap", "serve", "--port", str(self.port), "--data-dir",
             str(data_dir)], env=env, stdout=self.log, stderr=self.log,
            start_new_session=True)

    def wait_ready(self, timeout_s: float = 90.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"hdmap serve exited with {self.proc.returncode}; see "
                                   f"{self.log.name}")
            try:
                urllib.request.urlopen(self.url + "/healthz", timeout=1)
                return
            except OSError:
                time.sleep(0.2)
        raise TimeoutError("hdmap serve did not answer")

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        with contextlib.suppress(ProcessLookupError):  # its workers share its group: none
            os.killpg(self.proc.pid, signal.SIGKILL)  # may be left behind
        self.log.close()


def run_demo(opts: DemoOptions, say: Any, bar: Any) -> dict[str, Any]:
    """Run the demo; ``say(str)`` prints a line, ``bar`` is a rich Progress (or None)."""
    import httpx

    from hdmap.client import Uploader
    from hdmap.lab.sim.session import SimOptions
    from hdmap.lab.sim.truth import load_world, map_objects
    from hdmap.lab.sim.world import WorldSpec
    from hdmap.lab.sim.write import simulate
    from hdmap.service.db import open_engine
    from hdmap.service.keys import create_key
    from hdmap.store.sqlite import SqliteMapStore

    t_start = time.perf_counter()
    out = opts.out.resolve()
    sim_dir, data = out / "sim", out / "service"
    for d in (sim_dir, data):
        if d.exists() and any(d.iterdir()):
            raise FileExistsError(f"{d} is not empty; choose a new --out")
    data.mkdir(parents=True, exist_ok=True)
    spec = WorldSpec(n_avenues=2, n_streets=2, n_added=4, n_removed=4, seed=opts.seed)
    sim = SimOptions(sessions=opts.sessions, seed=opts.seed, fps=opts.fps,
                     duration_s=opts.duration_s, render=opts.perception != "oracle",
                     train_every=0)
    env = service_env(opts, data, sim_dir, os.environ)
    os.environ["HDMAP_CLIENT_STATE"] = str(out / "client-state")

    # simulate in a thread (the renderer releases the GIL); each drive is uploaded as soon
    # as it is written, while the next one renders
    ready: queue.Queue[str | None] = queue.Queue()
    sim_task = bar.add_task("simulating drives", total=opts.sessions) if bar else None
    failure: list[BaseException] = []

    current: list[str] = []

    def progress(sid: str, done: int, total: int) -> None:
        # a drive is complete (video closed, frames.csv written) once the next one starts
        if current and current[-1] != sid:
            ready.put(current[-1])
            if bar:
                bar.advance(sim_task)
        if not current or current[-1] != sid:
            current.append(sid)

    def simulate_all() -> None:
        try:
            simulate(sim_dir, sim, spec, progress)
            if current:
                ready.put(current[-1])
                if bar:
                    bar.advance(sim_task)
        except Exception as exc:  # noqa: BLE001 -- handed to the main thread, re-raised there
            failure.append(exc)
        finally:
            ready.put(None)

    (sim_dir / "truth").mkdir(parents=True, exist_ok=True)
    t_sim = time.perf_counter()
    sim_thread = threading.Thread(target=simulate_all, daemon=True)
    sim_thread.start()
    while not (sim_dir / "truth" / "hdmap_before.geojson").exists() and sim_thread.is_alive():
        time.sleep(0.05)
    if failure:
        raise failure[0]
    store = SqliteMapStore(data / "map.sqlite")
    n_survey = store.import_objects(map_objects(sim_dir / "truth" / "hdmap_before.geojson"))
    say(f"imported the simulated HD map: {n_survey} surveyed objects")
    engine = open_engine(f"sqlite:///{data / 'service.sqlite'}")
    _, device_key = create_key(engine, "device", "demo phone", "demo-phone")
    _, admin_key = create_key(engine, "admin", "demo admin")
    engine.dispose()
    service = _Service(data, env)
    jobs: dict[str, str] = {}
    try:
        service.wait_ready()
        say(f"service up at {service.url}/v1 (embedded: SQLite map and broker, local blobs)")
        up = Uploader(service.url, device_key, chunk_bytes=4 << 20)
        up_task = bar.add_task("uploading (tus)", total=opts.sessions) if bar else None
        while True:
            sid = ready.get()
            if sid is None:
                break
            res = up.upload(sim_dir / "bundles" / sid)
            jobs[sid] = res["job_id"]
            if bar:
                bar.advance(up_task)
        if failure:
            raise failure[0]
        sim_s = time.perf_counter() - t_sim
        finished = _follow(service.url, admin_key, jobs, bar)
        with httpx.Client(base_url=service.url + "/v1", timeout=60,
                          headers={"Authorization": f"Bearer {admin_key}"}) as c:
            fcs = {cid: _all_items(c, f"/collections/{cid}/items")
                   for cid in ("objects", "changes", "sessions")}
    finally:
        service.stop()
    world = load_world(sim_dir)
    report = _report(opts, world, finished, fcs, sim_s, time.perf_counter() - t_start)
    (out / "report.json").write_text(json.dumps(report, indent=2))
    from hdmap.lab.demo_plots import write_plots

    report["plots"] = write_plots(out, world, fcs, report)
    from hdmap.viewer.render import render_standalone

    (out / "viewer.html").write_text(render_standalone(
        fcs["objects"], fcs["changes"], fcs["sessions"], title="hdmap demo"))
    (out / "report.json").write_text(json.dumps(report, indent=2))
    return report


def _follow(url: str, key: str, jobs: dict[str, str], bar: Any) -> list[dict[str, Any]]:
    import httpx

    tasks = {sid: bar.add_task(f"job {sid[:8]}", total=100) if bar else None for sid in jobs}
    done: dict[str, dict[str, Any]] = {}
    deadline = time.monotonic() + 1800
    with httpx.Client(base_url=url + "/v1", timeout=30,
                      headers={"Authorization": f"Bearer {key}"}) as c:
        while len(done) < len(jobs) and time.monotonic() < deadline:
            for sid, job_id in jobs.items():
                if sid in done:
                    continue
                job = c.get(f"/jobs/{job_id}").json()
                frac = {"queued": 0.0, "validating": 0.05, "perceiving": 0.1 + 0.7 * float(
                    job.get("progress") or 0), "mapping": 0.9}.get(job["state"], 1.0)
                if bar:
                    bar.update(tasks[sid], completed=100 * frac,
                               description=f"job {sid[:8]} {job['state']}")
                if job["state"] in ("succeeded", "failed", "cancelled"):
                    done[sid] = job
            time.sleep(0.5)
    return [done[s] for s in jobs if s in done]


def _all_items(c: Any, path: str) -> dict[str, Any]:
    """Every feature of a collection, following rel=next (OGC API - Features paging)."""
    feats: list[dict[str, Any]] = []
    url: str | None = path + "?limit=10000"
    while url:
        r = c.get(url)
        r.raise_for_status()
        doc = r.json()
        feats += doc.get("features", [])
        url = next((lk["href"] for lk in doc.get("links", []) if lk.get("rel") == "next"), None)
    return {"type": "FeatureCollection", "features": feats}


def _objects_from(fc: dict[str, Any]) -> list[MapObject]:
    out = []
    for f in fc["features"]:
        lon, lat, *h = f["geometry"]["coordinates"]
        p = f["properties"]
        # the engine's status: a delete it found waits for a reviewer on the published map
        out.append(MapObject(str(f["id"]), p["class"], (lat, lon, h[0] if h else 0.0),
                             p.get("engine_status", p.get("status", "active"))))
    return out


def _report(opts: DemoOptions, world: Any, jobs: list[dict[str, Any]],
            fcs: dict[str, dict[str, Any]], sim_s: float, total_s: float) -> dict[str, Any]:
    final = _objects_from(fcs["objects"])
    sc = score(world, final, [], 2.0)
    stage_s = {k: 0.0 for k in REPORT_STAGES}
    for j in jobs:
        p = j.get("timings", {}).get("pipeline_s", {})
        for name, parts in REPORT_STAGES.items():
            stage_s[name] += sum(float(p.get(x, 0.0)) for x in parts)
    processing = sum(float(j.get("timings", {}).get(s, {}).get("seconds", 0.0))
                     for j in jobs for s in ("validating", "perceiving", "mapping"))
    recording = opts.sessions * opts.duration_s
    changes = fcs["changes"]["features"]
    by_action = {a: sum(1 for f in changes if f["properties"]["action"] == a)
                 for a in ("add", "delete", "move")}
    return {
        "options": {k: str(v) if isinstance(v, Path) else v for k, v in asdict(opts).items()},
        "planted": {"adds": len(world.added), "deletes": len(world.removed)},
        "found": {"adds": sc["n_added"], "deletes": sc["n_deleted"],
                  "false_deletes": sc["n_false_deletes"]},
        "changes_in_api": by_action,
        "scores": {k: sc[k] for k in ("add_precision", "add_recall", "delete_precision",
                                      "delete_recall", "keep_accuracy", "add_pos_err_median_m",
                                      "add_pos_err_p95_m")},
        "jobs": {"total": len(jobs), "succeeded": sum(j["state"] == "succeeded" for j in jobs),
                 "failed": [{"job_id": j["job_id"], "code": (j.get("error") or {}).get("code")}
                            for j in jobs if j["state"] != "succeeded"]},
        "stage_seconds": {k: round(v, 3) for k, v in stage_s.items()},
        "processing_s": round(processing, 3), "recording_s": recording,
        "real_time_factor": round(processing / recording, 3) if recording else None,
        "simulation_s": round(sim_s, 1), "wall_s": round(total_s, 1),
        "position_errors_m": _add_errors(world, final),
    }


def _add_errors(world: Any, final: list[MapObject]) -> list[float]:
    from hdmap.lab.bench.accuracy import match_pairs

    base = {lm.object_id for lm in world.before}
    new = [o for o in final if o.object_id not in base and o.status == "active"]
    truth = [lm for lm in world.after if lm.object_id in set(world.added)]
    return [round(d, 3) for _, _, d in match_pairs(new, truth, np.array(world.origin_llh), 2.0)]
