"""End-to-end speed of a job (decode to store) with the bundled ONNX models: the real-time
factor (processing seconds over recording seconds) and the split per stage (decode, detect,
depth, locate, cluster, match, store), on the demo's drives (``hdmap demo``: a Calgary block,
5 FPS, 30 s each) and on 30 FPS drives of the same world (where keyframe selection, every
0.1 s and 1 m, limits the work).

Each job runs as the worker runs it: the uploaded zip is read and checked
(``read_session``), ``perceive_session`` (poses, keyframes, decode, detect, depth, locate,
cluster), the hand-off encoded and decoded (``pipeline_codec``), ``map_perceived`` against a
SQLite map (fetch, align, apply; the drives are applied in order, as in the demo). Both wall
and CPU seconds are measured; on a shared machine the wall clock mostly measures the other
processes, while the CPU seconds are what the job costs: on two dedicated cores the job's
wall time is at most its CPU time (one core alone would do it in that time).

``--compare REV`` measures the same jobs with the perception and decoding files as they were
at REV (``src/hdmap/perception/*.py``, ``src/hdmap/bundle/images.py``; everything else from
the working tree), interleaved with the current code (order swapped every repeat), best of
``--repeats``; it also checks that both find exactly the same (a digest of every
detection, depth and observation, and the diff applied).

``--evidence both`` runs each job with the evidence images off (``PipelineOptions()``, as
before) and on at the service's defaults (``hdmap.service.options.evidence_options`` of the
default settings: crops, every 5th keyframe as a view, blurred, JPEG-encoded and written to
a local blob directory as ``store_perceived`` does), side by side; ``on`` runs only that.
The misses drawn after mapping (``store_misses``, a few 256 px JPEGs a session) are not in it.

Usage: python scripts/bench_e2e.py [--work DIR] [--sessions5 N] [--sessions30 N]
       [--repeats N] [--compare REV] [--keyframe-every-s S] [--real-every N ...]
       [--evidence off|on|both] [--json]
Each process loads the models and compiles (numba) once: that start-up is reported apart
(``startup_s``), as a worker pays it once, not per job.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
OWNED = ("src/hdmap/perception/onnx.py", "src/hdmap/perception/detector.py",
         "src/hdmap/perception/depth.py", "src/hdmap/perception/runtime.py",
         "src/hdmap/bundle/images.py")
#: the demo's world and drives (hdmap.lab.demo.run_demo)
WORLD = {"n_avenues": 2, "n_streets": 2, "n_added": 4, "n_removed": 4, "seed": 1}
PAPER = {"ms_per_frame": 208.0, "fps": 30.0, "gpu": "RTX 3070",
         "real_time_factor": 208.0 / (1000.0 / 30.0)}


def simulate(out: Path, fps: float, sessions: int) -> None:
    from hdmap.lab.sim.session import SimOptions
    from hdmap.lab.sim.world import WorldSpec
    from hdmap.lab.sim.write import simulate as sim

    if (out / "truth" / "hdmap_before.geojson").exists() and len(
            list((out / "bundles").glob("*/video.mp4"))) >= sessions:
        return
    if out.exists():
        shutil.rmtree(out)
    sim(out, SimOptions(sessions=sessions, seed=1, fps=fps, duration_s=30.0, render=True,
                        train_every=0), WorldSpec(**WORLD))


def zipped(sim_dir: Path) -> list[Path]:
    """Each bundle as the zip a phone uploads (made once)."""
    out = []
    zdir = sim_dir / "zips"
    zdir.mkdir(exist_ok=True)
    for b in sorted((sim_dir / "bundles").iterdir()):
        z = zdir / f"{b.name}.zip"
        if not z.exists():
            tmp = z.with_suffix(".part")
            with zipfile.ZipFile(tmp, "w", zipfile.ZIP_STORED) as zf:
                for f in sorted(b.iterdir()):
                    zf.write(f, f"{b.name}/{f.name}")
            tmp.rename(z)
        out.append(z)
    return out


def session_order(sim_dir: Path) -> list[str]:
    """The drives in simulation order (``truth/sessions/*.json`` ``index``), as the demo
    uploads them."""
    metas = [json.loads(m.read_text()) for m in (sim_dir / "truth" / "sessions").glob("*.json")]
    return [str(m["session_id"]) for m in sorted(metas, key=lambda m: int(m["index"]))]


# -- the child: one process, one code variant, one scenario --------------------------------

def _models(real_every: int | None) -> Any:
    """The bundled models; ``real_every``: the real-image detector's keyframe stride (None:
    the default, 0: without it, our detector alone as before issue 25)."""
    from hdmap.perception.onnx import REAL_DETECTOR_EVERY, load_models, models_dir

    if real_every != 0:
        return load_models(real_every=real_every or REAL_DETECTOR_EVERY)
    ours = Path(tempfile.mkdtemp(prefix="bench-e2e-ours-"))
    for name in ("hdmap-det-s", "hdmap-depth-s"):
        (ours / name).symlink_to(models_dir() / name)
    return load_models(ours)


def child(sim_dir: Path, n: int, keyframe_every_s: float | None = None,
          real_every: int | None = None, evidence: bool = False) -> dict[str, Any]:
    import dataclasses

    import numpy as np

    import hdmap
    from hdmap.bundle.validate import read_session
    from hdmap.geo.projection import locate
    from hdmap.lab.bench.accuracy import score
    from hdmap.lab.sim.truth import load_world, map_objects
    from hdmap.pipeline.codec import decode_perceived, encode_perceived
    from hdmap.pipeline.run import PipelineOptions, map_perceived, perceive_session
    from hdmap.store.sqlite import SqliteMapStore

    w0, c0 = time.perf_counter(), time.process_time()
    perception = _models(real_every)
    locate(np.array([[320.0, 180.0]]), np.array([10.0]), np.array(
        [[500.0, 0, 320], [0, 500.0, 180], [0, 0, 1]]), np.eye(3)[None],
        np.array([[51.0, -114.0, 1000.0]]))  # numba: loaded once per process
    blank = np.zeros((360, 640, 3), np.uint8)
    perception.detector([blank])
    if perception.depth is not None:
        perception.depth(blank)
    startup = {"wall_s": round(time.perf_counter() - w0, 3),
               "cpu_s": round(time.process_time() - c0, 3)}
    opts = PipelineOptions() if keyframe_every_s is None else PipelineOptions(
        keyframe_every_s=keyframe_every_s)
    if evidence:
        from hdmap.config import load_settings
        from hdmap.service.options import evidence_options

        opts = dataclasses.replace(opts, evidence=evidence_options(load_settings()))
    zips = {z.stem: z for z in zipped(sim_dir)}
    order = [s for s in session_order(sim_dir) if s in zips][:n]
    jobs = []
    with tempfile.TemporaryDirectory(prefix="bench-e2e-") as tmp:
        store = SqliteMapStore(Path(tmp) / "map.sqlite")
        store.import_objects(map_objects(sim_dir / "truth" / "hdmap_before.geojson"))
        for sid in order:
            w, c = time.perf_counter(), time.process_time()
            session = read_session(zips[sid], opts.read)
            w1, c1 = time.perf_counter(), time.process_time()
            p = perceive_session(session, perception, opts)
            evidence_bytes = 0
            if p.evidence is not None:  # written as the service's blob store writes them
                for name, data in p.evidence.images.items():
                    (Path(tmp) / f"{sid}-{name}.jpg").write_bytes(data)
                    evidence_bytes += len(data)
            w2, c2 = time.perf_counter(), time.process_time()
            p2 = decode_perceived(encode_perceived(p))
            res = map_perceived(p2, store, opts)
            w3, c3 = time.perf_counter(), time.process_time()
            f = session.frames
            assert f is not None
            t = np.sort(f.t_ns)
            dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
            stages = {"validate": round(w1 - w, 4), **res.timings_s,
                      "handoff": round(w3 - w2 - sum(res.timings_s.get(k, 0.0)
                                                     for k in ("fetch", "align", "apply")), 4)}
            jobs.append({
                "session_id": sid, "recording_s": round((float(t[-1] - t[0]) + dt) / 1e9, 3),
                "wall_s": round(w3 - w, 3), "cpu_s": round(c3 - c, 3),
                "cpu_split_s": {"read": round(c1 - c, 3), "perceive": round(c2 - c1, 3),
                                "map": round(c3 - c2, 3)},
                "stages_s": stages, "counts": res.counts, "evidence_bytes": evidence_bytes,
                "bundle_bytes": zips[sid].stat().st_size,
                "digest": _digest(p, res.adds, res.deletes)})
        sc = score(load_world(sim_dir), store.all_objects(), [], 2.0)
    keys = ("add_precision", "add_recall", "delete_precision", "delete_recall",
            "keep_accuracy", "add_pos_err_median_m", "n_added", "n_deleted")
    return {"hdmap": str(Path(hdmap.__file__).parent), "startup": startup, "jobs": jobs,
            "load_avg": os.getloadavg(), "map_score": {k: sc.get(k) for k in keys}}


def _digest(p: Any, adds: list[str], deletes: list[str]) -> str:
    import numpy as np

    h = hashlib.sha256()
    d = p.det
    for a in (d.frame, d.confidence, d.box_xyxy, d.depth_m, p.key_t_ns):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update("\n".join(map(str, d.cls)).encode())
    for o in p.observations:
        h.update(repr((o.cls, tuple(round(float(x), 9) for x in o.llh), o.n_frames,
                       round(o.mean_confidence, 9))).encode())
    h.update(repr((len(adds), sorted(deletes))).encode())
    return h.hexdigest()[:16]


# -- the parent --------------------------------------------------------------------------

def baseline_tree(rev: str, dest: Path) -> Path:
    """The working tree's ``src`` with the perception and decoding files as at ``rev``."""
    shutil.copytree(REPO / "src", dest / "src", ignore=shutil.ignore_patterns("__pycache__"))
    for f in OWNED:
        old = subprocess.run(["git", "-C", str(REPO), "show", f"{rev}:{f}"], check=True,
                             capture_output=True).stdout
        (dest / f).write_bytes(old)
    return dest / "src"


def run_child(src: Path | None, sim_dir: Path, n: int,
              keyframe_every_s: float | None = None,
              real_every: int | None = None, evidence: bool = False) -> dict[str, Any]:
    env = dict(os.environ)
    env.setdefault("HDMAP_MODELS_DIR", str(REPO / "models"))
    if src is not None:
        env["PYTHONPATH"] = str(src)
    extra = [] if keyframe_every_s is None else ["--keyframe-every-s", str(keyframe_every_s)]
    extra += [] if real_every is None else ["--real-every", str(real_every)]
    extra += ["--evidence", "on"] if evidence else []
    out = subprocess.run([sys.executable, __file__, "--child", str(sim_dir), "--n", str(n),
                          *extra], env=env, check=True, capture_output=True, text=True)
    doc: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    return doc


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Best of the repeats (least CPU) for each job, then totals and the demo's stages."""
    from hdmap.lab.demo import REPORT_STAGES

    best: dict[str, dict[str, Any]] = {}
    for r in runs:
        for j in r["jobs"]:
            if j["session_id"] not in best or j["cpu_s"] < best[j["session_id"]]["cpu_s"]:
                best[j["session_id"]] = j
    jobs = list(best.values())
    rec = sum(j["recording_s"] for j in jobs)
    wall = sum(j["wall_s"] for j in jobs)
    cpu = sum(j["cpu_s"] for j in jobs)
    report = {**REPORT_STAGES, "evidence": ("evidence",)}
    stages = {k: 0.0 for k in report}
    for j in jobs:
        s = j["stages_s"]
        for name, parts in report.items():
            stages[name] += sum(float(s.get(x, 0.0)) for x in parts)
        stages["store"] += float(s.get("handoff", 0.0))
    keyframes = sum(int(j["counts"].get("keyframes", 0)) for j in jobs)
    return {"jobs": len(jobs), "recording_s": round(rec, 1), "keyframes": keyframes,
            "frames": sum(int(j["counts"].get("frames", 0)) for j in jobs),
            "wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
            "rtf_wall": round(wall / rec, 3) if rec else None,
            "rtf_cpu": round(cpu / rec, 3) if rec else None,
            "cpu_ms_per_keyframe": round(1000 * cpu / keyframes, 1) if keyframes else None,
            "stage_wall_s": {k: round(v, 2) for k, v in stages.items()},
            "cpu_split_s": {k: round(sum(j["cpu_split_s"][k] for j in jobs), 2)
                            for k in ("read", "perceive", "map")},
            "startup_s": min((r["startup"] for r in runs), key=lambda s: s["cpu_s"]),
            "digests": {j["session_id"]: j["digest"] for j in jobs},
            "observations": sum(int(j["counts"].get("observations", 0)) for j in jobs),
            "map_score": runs[0]["map_score"],
            "evidence_share_of_bundle": round(
                sum(j.get("evidence_bytes", 0) for j in jobs)
                / max(1, sum(j.get("bundle_bytes", 0) for j in jobs)), 4),
            "load_avg": [round(x, 1) for r in runs for x in r["load_avg"][:1]]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "hdmap-bench-e2e",
                    help="where the simulated drives are kept (rendered once, 5-10 min)")
    ap.add_argument("--sessions5", type=int, default=6, help="demo drives (5 FPS) to run")
    ap.add_argument("--sessions30", type=int, default=1, help="30 FPS drives to run")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--compare", metavar="REV", default=None)
    ap.add_argument("--keyframe-every-s", type=float, default=None,
                    help="keyframe spacing (default: PipelineOptions, 0.1 s); changes results")
    ap.add_argument("--real-every", type=int, nargs="+", default=None, metavar="N",
                    help="variants side by side: the real-image detector on every N-th "
                         "keyframe (0: without it, our detector alone)")
    ap.add_argument("--evidence", choices=("off", "on", "both"), default="off",
                    help="evidence images off (PipelineOptions()), on (the service's "
                         "defaults) or both side by side")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--child", type=Path, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, default=0, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child is not None:
        print(json.dumps(child(a.child, a.n, a.keyframe_every_s,
                               a.real_every[0] if a.real_every else None,
                               a.evidence == "on")))
        return
    scen = {"demo 5 FPS": (a.work / "sim5", 5.0, a.sessions5),
            "30 FPS": (a.work / "sim30", 30.0, a.sessions30)}
    scen = {k: v for k, v in scen.items() if v[2] > 0}
    for sim_dir, fps, n in scen.values():
        simulate(sim_dir, fps, n)
        zipped(sim_dir)
    variants: dict[str, tuple[Path | None, int | None, bool]] = {
        "current": (None, None, a.evidence == "on")}
    tmp = tempfile.TemporaryDirectory(prefix="bench-e2e-base-")
    if a.compare:
        variants = {f"at {a.compare}": (baseline_tree(a.compare, Path(tmp.name)), None,
                                        a.evidence == "on"), **variants}
    if a.real_every:
        variants = {("without the real-image detector" if k == 0 else
                     f"real-image detector every {k}"): (None, k, a.evidence == "on")
                    for k in a.real_every}
    if a.evidence == "both":
        variants = {f"{v}, evidence {e}": (src, k, e == "on")
                    for v, (src, k, _) in variants.items() for e in ("off", "on")}
    runs: dict[str, dict[str, list[dict[str, Any]]]] = {
        s: {v: [] for v in variants} for s in scen}
    load0 = os.getloadavg()
    for r in range(a.repeats):
        names = list(variants) if r % 2 == 0 else list(variants)[::-1]
        for s, (sim_dir, _, n) in scen.items():
            for v in names:
                runs[s][v].append(run_child(variants[v][0], sim_dir, n, a.keyframe_every_s,
                                            variants[v][1], variants[v][2]))
                if not a.json:
                    j = runs[s][v][-1]["jobs"]
                    print(f"  repeat {r + 1} {s} {v}: wall {sum(x['wall_s'] for x in j):.1f} s, "
                          f"CPU {sum(x['cpu_s'] for x in j):.1f} s", flush=True)
    tmp.cleanup()
    doc: dict[str, Any] = {"paper": PAPER, "cores": os.cpu_count(),
                           "load_avg_start": [round(x, 1) for x in load0],
                           "load_avg_end": [round(x, 1) for x in os.getloadavg()],
                           "scenarios": {s: {v: summarise(rs) for v, rs in by.items()}
                                         for s, by in runs.items()}}
    for s, by in doc["scenarios"].items():
        digests = {v: d["digests"] for v, d in by.items()}
        doc["scenarios"][s]["same_results"] = len({json.dumps(d, sort_keys=True)
                                                   for d in digests.values()}) == 1
    if a.json:
        print(json.dumps(doc, indent=2))
        return
    print(f"cores {doc['cores']}, load average {doc['load_avg_start']} -> {doc['load_avg_end']}"
          f"; paper: {PAPER['ms_per_frame']:.0f} ms a frame on an {PAPER['gpu']}, RTF "
          f"{PAPER['real_time_factor']:.1f} at 30 FPS")
    for s, by in doc["scenarios"].items():
        print(f"\n{s}  (same results across variants: {by['same_results']})")
        for v, d in by.items():
            if v == "same_results":
                continue
            print(f"  {v}: {d['jobs']} jobs, {d['recording_s']} s recorded, {d['frames']} "
                  f"frames, {d['keyframes']} keyframes; wall {d['wall_s']} s (RTF "
                  f"{d['rtf_wall']}), CPU {d['cpu_s']} s (RTF {d['rtf_cpu']}, "
                  f"{d['cpu_ms_per_keyframe']} ms a keyframe); start-up {d['startup_s']}")
            print("    wall per stage: " + ", ".join(f"{k} {x}" for k, x in
                                                     d["stage_wall_s"].items()))
            print("    CPU: " + ", ".join(f"{k} {x}" for k, x in d["cpu_split_s"].items()))
            print(f"    evidence {100 * d['evidence_share_of_bundle']:.2f} % of the bundles; "
                  f"{d['observations']} observations; map after the drives: "
                  + ", ".join(f"{k} {x}" for k, x in d["map_score"].items()))


if __name__ == "__main__":
    main()
