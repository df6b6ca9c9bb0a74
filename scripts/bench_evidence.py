"""Benchmark the evidence images (issue 28 item 1): their storage per session against the
session's bundle, and ``GET /v1/changes/{id}/evidence`` latency, through the real service.

Rendered ``hdmap sim`` drives (the demo's world: 2 x 2 blocks with 4 planted additions and 4
removals) are uploaded over tus to a real ``hdmap serve`` (uvicorn, its embedded Celery
worker, SQLite map, local blobs) with the simulator's oracle as the perception plug-in and
the evidence settings at their defaults. Per session: the zipped bundle's bytes, the
evidence the perception stage stored (crops, keyframes, views, index) and the mapping stage
(missed views), and their ratio; the seconds the perception stage spent on it against the
whole stage. Then ``--requests`` GETs of the evidence of every add and delete, round robin,
and of the images they list (200, and 304 with ``If-None-Match``): p50 / p95 in ms.

The simulator's bundles are an H.264-like ``video.mp4`` of plain rendered scenes, which a
video codec squeezes far below what per-image JPEGs can be; the collector (docs/collect.md)
uploads JPEG stills (1280 x 720, quality 0.85, a few a second). So the same images are also
measured on the real street photos in ``tests/data/real_images`` (their labelled boxes as
the detections; ``dynamic_obstacle`` boxes blurred): each photo as the collector would store
it against its view, crops and keyframes at the defaults, and the ratio a collector bundle
would have with the simulated sessions' images per keyframe.

Usage: python scripts/bench_evidence.py [--sessions 6] [--duration 30] [--fps 30]
                                        [--width 640] [--height 360] [--requests 300]
                                        [--real-images DIR] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from hdmap.client import Uploader
from hdmap.lab.demo import _Service
from hdmap.lab.sim.session import SimOptions
from hdmap.lab.sim.truth import map_objects
from hdmap.lab.sim.world import WorldSpec
from hdmap.lab.sim.write import simulate
from hdmap.mapping.types import CLASSES
from hdmap.pipeline.evidence import (
    EvidenceOptions,
    blur_boxes,
    crop,
    downscale,
    encode_jpeg,
)
from hdmap.service.db import open_engine
from hdmap.service.keys import create_key
from hdmap.store.sqlite import SqliteMapStore

SRC = Path(__file__).resolve().parents[1] / "src"
REAL = Path(__file__).resolve().parents[1] / "tests" / "data" / "real_images"


def _pct(v: list[float]) -> tuple[float, float]:
    return float(np.percentile(v, 50)), float(np.percentile(v, 95))


def _dir_bytes(d: Path, mapping: bool) -> int:
    """The evidence the perception stage (``mapping`` False) or the mapping stage stored."""
    if not d.is_dir():
        return 0
    return sum(p.stat().st_size for p in d.iterdir()
               if (p.name.startswith("miss") is mapping))


def run(args: argparse.Namespace) -> dict[str, Any]:
    root = Path(tempfile.mkdtemp(prefix="hdmap-bench-evidence-"))
    try:
        return _run(args, root)
    finally:
        shutil.rmtree(root, ignore_errors=True)


def _run(args: argparse.Namespace, root: Path) -> dict[str, Any]:
    sim_dir, data = root / "sim", root / "service"
    t0 = time.perf_counter()
    res = simulate(sim_dir, SimOptions(sessions=args.sessions, seed=1, fps=args.fps,
                                       duration_s=args.duration, width=args.width,
                                       height=args.height, train_every=0),
                   WorldSpec(n_avenues=2, n_streets=2, n_added=4, n_removed=4, seed=1))
    sim_s = time.perf_counter() - t0
    data.mkdir()
    SqliteMapStore(data / "map.sqlite").import_objects(
        map_objects(sim_dir / "truth" / "hdmap_before.geojson"))
    engine = open_engine(f"sqlite:///{data / 'service.sqlite'}")
    device = create_key(engine, "device", "bench phone", "bench-phone")[1]
    analyst = create_key(engine, "analyst", "bench analyst")[1]
    engine.dispose()
    env = {k: v for k, v in os.environ.items() if not k.startswith("HDMAP_")}
    env |= {"HDMAP_DATA_DIR": str(data), "HDMAP_SIM_DIR": str(sim_dir),
            "HDMAP_PERCEPTION": "hdmap.lab.demo:oracle_perception",
            "HDMAP_DELETE_RULE": "evidence", "HDMAP_LOG_LEVEL": "warning",
            "HDMAP_RATE_LIMIT_PER_MINUTE": "1000000", "HDMAP_EMBEDDED_WORKERS": "1",
            "PYTHONPATH": os.pathsep.join([str(SRC), env.get("PYTHONPATH", "")])}
    os.environ["HDMAP_CLIENT_STATE"] = str(root / "client-state")
    svc = _Service(data, env)
    try:
        svc.wait_ready()
        up = Uploader(svc.url, device)
        jobs = {s.session_id: up.upload(res.bundle(s))["job_id"] for s in res.sessions}
        with httpx.Client(base_url=svc.url + "/v1", timeout=60,
                          headers={"Authorization": f"Bearer {analyst}"}) as c:
            done = _follow(c, jobs)
            sessions = _storage(res, root, data, done)
            latency = _latency(c, args.requests)
    finally:
        svc.stop()
    return {"sim": {"sessions": args.sessions, "duration_s": args.duration, "fps": args.fps,
                    "width": args.width, "height": args.height,
                    "simulate_s": round(sim_s, 1)},
            "sessions": sessions, "latency": latency, **_totals(sessions)}


def _follow(c: httpx.Client, jobs: dict[str, str], timeout_s: float = 1800) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    out: dict[str, Any] = {}
    while len(out) < len(jobs) and time.monotonic() < deadline:
        for sid, jid in jobs.items():
            if sid not in out:
                job = c.get(f"/jobs/{jid}").json()
                if job["state"] in ("succeeded", "failed", "cancelled"):
                    out[sid] = job
        time.sleep(0.5)
    bad = {s: j.get("state") for s, j in out.items() if j.get("state") != "succeeded"}
    if len(out) < len(jobs) or bad:
        raise RuntimeError(f"jobs did not all succeed: {bad or 'timed out'}")
    return out


def _storage(res: Any, root: Path, data: Path, done: dict[str, Any]) -> list[dict[str, Any]]:
    out = []
    for s in res.sessions:
        sid = s.session_id
        z = Path(shutil.make_archive(str(root / "zips" / sid), "zip", res.bundle(s)))
        ev = data / "blobs" / "evidence" / sid
        perceived = data / "blobs" / "perceived" / f"{sid}.npz"
        job = done[sid]
        t = job.get("timings", {}).get("pipeline_s", {})
        stage = sum(float(t.get(k, 0.0)) for k in ("download", "validate", "poses",
                                                    "perceive", "locate", "cluster",
                                                    "evidence"))
        names = [p.name for p in ev.iterdir()] if ev.is_dir() else []
        out.append({
            "session_id": sid, "bundle_bytes": z.stat().st_size,
            "evidence_perception_bytes": _dir_bytes(ev, False),
            "evidence_mapping_bytes": _dir_bytes(ev, True),
            "perceived_bytes": perceived.stat().st_size if perceived.exists() else 0,
            "crops": sum(n.startswith("crop-") for n in names),
            "views": sum(n.startswith("view-") for n in names),
            "misses": sum(n.startswith("miss-") for n in names),
            "keyframes": int(job["counts"].get("keyframes", 0)),
            "evidence_s": round(float(t.get("evidence", 0.0)), 3),
            "perception_stage_s": round(stage, 3)})
    return out


def _totals(sessions: list[dict[str, Any]]) -> dict[str, Any]:
    ratio = [(s["evidence_perception_bytes"] + s["evidence_mapping_bytes"]) / s["bundle_bytes"]
             for s in sessions]
    time_share = [s["evidence_s"] / s["perception_stage_s"] for s in sessions
                  if s["perception_stage_s"] > 0]
    return {"evidence_over_bundle": {"median": round(float(np.median(ratio)), 4),
                                     "max": round(max(ratio), 4)},
            "evidence_time_share": round(float(np.median(time_share)), 3) if time_share
            else None}


def _latency(c: httpx.Client, n: int) -> dict[str, Any]:
    feats = c.get("/collections/changes/items", params={"limit": 10000}).json()["features"]
    chosen = [f for f in feats if f["properties"]["action"] in ("add", "delete")]
    if not chosen:
        raise RuntimeError("no add or delete to ask the evidence of")
    docs, t_ev = [], []
    for i in range(n):
        f = chosen[i % len(chosen)]
        t = time.perf_counter()
        r = c.get(f"/changes/{f['id']}/evidence")
        t_ev.append((time.perf_counter() - t) * 1000)
        r.raise_for_status()
        if i < len(chosen):
            docs.append(r.json())
    urls = [it["url"].removeprefix("/v1") for d in docs for it in d["items"]]
    t_img, t_304 = [], []
    for i in range(min(n, len(urls) * 4) if urls else 0):
        u = urls[i % len(urls)]
        t = time.perf_counter()
        r = c.get(u)
        t_img.append((time.perf_counter() - t) * 1000)
        t = time.perf_counter()
        r304 = c.get(u, headers={"If-None-Match": r.headers["etag"]})
        t_304.append((time.perf_counter() - t) * 1000)
        assert r.status_code == 200 and r304.status_code == 304
    items = [len(d["items"]) for d in docs]
    out: dict[str, Any] = {
        "changes": len(chosen), "adds": sum(f["properties"]["action"] == "add" for f in chosen),
        "deletes": sum(f["properties"]["action"] == "delete" for f in chosen),
        "items_per_change_median": float(np.median(items)), "requests": n,
        "evidence_ms_p50_p95": [round(x, 2) for x in _pct(t_ev)]}
    if t_img:
        out["image_ms_p50_p95"] = [round(x, 2) for x in _pct(t_img)]
        out["image_304_ms_p50_p95"] = [round(x, 2) for x in _pct(t_304)]
    return out


def real_images(folder: Path, sessions: list[dict[str, Any]]) -> dict[str, Any]:
    """Per real photo: its bytes as a collector frame (long side 1280, JPEG quality 85),
    and at the evidence defaults its view and per labelled box a crop (after blurring its
    dynamic boxes). The collector-bundle ratio: views per keyframe, crops and misses per
    keyframe as in the simulated sessions (the views include those made for observations
    whose detections fell on no regular view; every still a keyframe, as at the collector's
    few frames a second)."""
    import cv2

    opts = EvidenceOptions()
    frame, view, per_box = [], [], []
    for path in sorted((folder / "images").glob("*.jpg")):
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            continue
        img, _ = downscale(img, 1280)
        h, w = img.shape[:2]
        label = folder / "labels" / (path.stem + ".txt")
        rows = [r.split() for r in label.read_text().splitlines() if r.strip()] \
            if label.exists() else []
        boxes = np.array([[(float(cx) - float(bw) / 2) * w, (float(cy) - float(bh) / 2) * h,
                           (float(cx) + float(bw) / 2) * w, (float(cy) + float(bh) / 2) * h]
                          for _, cx, cy, bw, bh in rows]).reshape(-1, 4)
        dyn = np.array([CLASSES[int(r[0])] == "dynamic_obstacle" for r in rows], bool)
        frame.append(len(encode_jpeg(img, 85)))
        blurred = blur_boxes(img, boxes[dyn])
        small, _ = downscale(blurred, opts.keyframe_px)
        view.append(len(encode_jpeg(small, opts.jpeg_quality)))
        for b in boxes[~dyn]:
            per_box.append(len(encode_jpeg(crop(blurred, b, opts.crop_margin, opts.crop_px),
                                           opts.jpeg_quality)))
    kf = sum(s["keyframes"] for s in sessions) or 1
    obs_per_kf = sum(s["crops"] for s in sessions) / kf
    miss_per_kf = sum(s["misses"] for s in sessions) / kf
    views_per_kf = sum(s["views"] for s in sessions) / kf
    f, v = float(np.median(frame)), float(np.median(view))
    b = float(np.median(per_box)) if per_box else 0.0
    ratio = (views_per_kf * v + obs_per_kf * b + miss_per_kf * v) / f
    return {"photos": len(frame), "boxes": len(per_box), "frame_kb": round(f / 1e3, 1),
            "view_kb": round(v / 1e3, 1), "crop_kb": round(b / 1e3, 1),
            "views_per_keyframe": round(views_per_kf, 3),
            "observations_per_keyframe": round(obs_per_kf, 3),
            "misses_per_keyframe": round(miss_per_kf, 3),
            "collector_ratio": round(ratio, 4)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sessions", type=int, default=6)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=360)
    ap.add_argument("--requests", type=int, default=300)
    ap.add_argument("--real-images", type=Path, default=REAL)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    r = run(args)
    r["real_images"] = real_images(args.real_images, r["sessions"])
    if args.json:
        print(json.dumps(r, indent=2))
        return
    print(f"{args.sessions} rendered drives of {args.duration:g} s at {args.fps:g} fps, "
          f"{args.width} x {args.height} (simulated in {r['sim']['simulate_s']} s)")
    print(f"{'session':10} {'bundle MB':>9} {'perc. kB':>8} {'miss kB':>7} {'ratio':>6} "
          f"{'crops':>5} {'views':>5} {'misses':>6} {'ev s':>5} {'stage s':>7}")
    for s in r["sessions"]:
        ev = s["evidence_perception_bytes"] + s["evidence_mapping_bytes"]
        print(f"{s['session_id'][:8]:10} {s['bundle_bytes'] / 1e6:9.2f} "
              f"{s['evidence_perception_bytes'] / 1e3:8.1f} "
              f"{s['evidence_mapping_bytes'] / 1e3:7.1f} {ev / s['bundle_bytes']:6.2%} "
              f"{s['crops']:5d} {s['views']:5d} {s['misses']:6d} {s['evidence_s']:5.2f} "
              f"{s['perception_stage_s']:7.2f}")
    e = r["evidence_over_bundle"]
    print(f"evidence / bundle: median {e['median']:.2%}, max {e['max']:.2%} (target <= 5 %); "
          f"share of the perception stage's time: {r['evidence_time_share']}")
    lat = r["latency"]
    print(f"/evidence over {lat['changes']} changes ({lat['adds']} adds, {lat['deletes']} "
          f"deletes; median {lat['items_per_change_median']:g} items), {lat['requests']} "
          f"requests: p50 {lat['evidence_ms_p50_p95'][0]} ms, p95 "
          f"{lat['evidence_ms_p50_p95'][1]} ms (target p50 <= 50 ms)")
    if "image_ms_p50_p95" in lat:
        print(f"image: p50 {lat['image_ms_p50_p95'][0]} ms, p95 {lat['image_ms_p50_p95'][1]}"
              f" ms; 304: p50 {lat['image_304_ms_p50_p95'][0]} ms")
    q = r["real_images"]
    print(f"real photos ({q['photos']}, {q['boxes']} boxes): a collector frame "
          f"{q['frame_kb']} kB, a view {q['view_kb']} kB, a crop {q['crop_kb']} kB; with "
          f"{q['views_per_keyframe']} views, {q['observations_per_keyframe']} crops and "
          f"{q['misses_per_keyframe']} misses per keyframe a collector bundle's evidence is "
          f"{q['collector_ratio']:.2%} of it (target <= 5 %)")


if __name__ == "__main__":
    sys.exit(main())
