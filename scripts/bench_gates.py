"""The plausibility gates (hdmap.pipeline.gates) on simulated drives: what fraction of each
class's located detections they drop, for true detections (the box centre lies in a truth box
of the same class in that frame, grown by 3 px; truth from the simulator's noise-free oracle)
and for false ones.

Perception: the oracle (noisy: missed detections, pixel jitter, depth error, random false
boxes; works on --no-render simulations) or the ONNX reference models (rendered simulations).
The detections are located exactly as hdmap.pipeline does (its keyframes, usable-detection
filter and locate; the pipeline is not changed).
With --accuracy, the map-update scores (hdmap.lab.bench.accuracy.score) of the pipeline with the
oracle as is and with the oracle's detections gated first (GatedPerception below: the same
keep mask the pipeline's mapping stage would compute), on the same simulated sessions.
Usage: python scripts/bench_gates.py [--data SIM_DIR] [--perception oracle|onnx]
       [--sessions 2] [--duration 30] [--accuracy] [--json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from hdmap.bundle.model import Session
from hdmap.bundle.validate import read_session
from hdmap.geo.geodesy import enu_from_geodetic
from hdmap.lab.sim.oracle import OracleNoise, OraclePerception
from hdmap.lab.sim.truth import load_cameras, load_world
from hdmap.pipeline import run as pl
from hdmap.pipeline.gates import GateLimits, camera_height_m, gate_located, measure
from hdmap.pipeline.poses import frame_poses
from hdmap.ports import Detections, Perception

GROW_PX = 3.0


def true_detections(det: Detections, truth: OraclePerception, sid: str,
                    frame_t_ns: np.ndarray) -> np.ndarray:
    """(N,) a detection's box centre lies in a noise-free truth box of its class grown by
    3 px (boxes of thin posts are 2-3 px wide: an IoU test would call jittered ones false)."""
    cam = truth.cameras[sid]
    out = np.zeros(len(det), dtype=bool)
    uv = det.centre_uv()
    for f in np.unique(det.frame):
        cf = int(np.clip(np.searchsorted(cam.t_ns, frame_t_ns[f]), 0, len(cam.t_ns) - 1))
        tb = truth.truth_boxes(cam, cf)
        if not tb:
            continue
        boxes = np.array([t.box_xyxy for t in tb])
        cls = np.array([truth.cls[t.index] for t in tb])
        sel = np.flatnonzero(det.frame == f)
        u, v = uv[sel, 0:1], uv[sel, 1:2]
        inside = (u >= boxes[None, :, 0] - GROW_PX) & (u <= boxes[None, :, 2] + GROW_PX) & (
            v >= boxes[None, :, 1] - GROW_PX) & (v <= boxes[None, :, 3] + GROW_PX)
        out[sel] = (inside & (det.cls[sel][:, None] == cls[None, :])).any(1)
    return out


def run(sim_dir: Path, limits: GateLimits, perception: str = "oracle") -> dict[str, Any]:
    world = load_world(sim_dir)
    cameras = load_cameras(sim_dir)
    truth = OraclePerception(world, cameras, OracleNoise.none())
    if perception == "oracle":
        port: Any = OraclePerception(world, cameras)
    else:
        from hdmap.perception.onnx import load_models

        port = load_models()
    opts = pl.PipelineOptions()
    per: dict[str, dict[str, Any]] = {}
    reasons: dict[str, int] = {}
    heights: dict[str, list[float]] = {}
    for b in sorted((sim_dir / "bundles").iterdir()):
        s = read_session(b, opts.read)
        poses = frame_poses(s, opts.read.gnss_provider_preference, opts.read.max_gnss_gap_s)
        origin = poses.position_llh[np.flatnonzero(poses.usable)[0]]
        cam_enu = enu_from_geodetic(np.nan_to_num(poses.position_llh), origin)
        usable = poses.usable & (pl._frame_h_acc(s, poses, opts) <= opts.max_h_acc_m)
        keys = pl.select_keyframes(poses.t_ns, cam_enu, usable, opts.keyframe_every_s,
                                   opts.keyframe_every_m)
        det = pl._usable_detections(port.detect(s, keys, poses=poses), opts)
        llh = pl._locate(s, poses, det)
        k = s.intrinsics
        assert k is not None
        keep, counts = gate_located(s, poses, keys, det, llh, limits)
        m = measure(det, llh, poses.position_llh[det.frame], k.K, poses.position_llh[keys],
                    camera_height_m(s), (k.width, k.height))
        assert s.frames is not None
        fp = ~true_detections(det, truth, s.session_id, s.frames.t_ns)
        for key, n in counts.items():
            reasons[key] = reasons.get(key, 0) + n
        for c in np.unique(det.cls):
            row = per.setdefault(str(c), {"true": 0, "true_dropped": 0, "false": 0,
                                          "false_dropped": 0})
            sel = det.cls == c
            row["true"] += int((sel & ~fp).sum())
            row["true_dropped"] += int((sel & ~fp & ~keep).sum())
            row["false"] += int((sel & fp).sum())
            row["false_dropped"] += int((sel & fp & ~keep).sum())
            heights.setdefault(str(c), []).extend(m.height_m[sel & ~fp].tolist())
    for c, row in per.items():
        row["true_dropped_pct"] = round(100 * row["true_dropped"] / max(row["true"], 1), 2)
        hs = np.array(heights[c])
        row["height_m_p1_p50_p99"] = [round(float(np.percentile(hs, q)), 2)
                                      for q in (1, 50, 99)] if len(hs) else []
    t = sum(r["true"] for r in per.values())
    td = sum(r["true_dropped"] for r in per.values())
    f = sum(r["false"] for r in per.values())
    fd = sum(r["false_dropped"] for r in per.values())
    return {"perception": perception, "classes": dict(sorted(per.items())),
            "reasons": dict(sorted(reasons.items())),
            "true": t, "true_dropped_pct": round(100 * td / max(t, 1), 3),
            "false": f, "false_dropped_pct": round(100 * fd / max(f, 1), 2)}


class GatedPerception:
    """A perception whose detections pass the gates first: located as the pipeline locates
    them (default read options), gated, the kept ones returned; drop counts in ``counts``."""

    def __init__(self, inner: Perception, limits: GateLimits) -> None:
        self.inner, self.limits, self.name = inner, limits, f"gated-{inner.name}"
        self.counts: dict[str, int] = {}

    def detect(self, session: Session, frames: np.ndarray, **kw: Any) -> Detections:
        det = self.inner.detect(session, frames, **kw)
        opts = pl.PipelineOptions()
        poses = frame_poses(session, opts.read.gnss_provider_preference,
                            opts.read.max_gnss_gap_s)
        det = pl._usable_detections(det, opts)
        llh = pl._locate(session, poses, det)
        keep, counts = gate_located(session, poses, np.asarray(frames), det, llh, self.limits)
        for key, n in counts.items():
            self.counts[key] = self.counts.get(key, 0) + n
        return det.select(keep)


def accuracy(sim_dir: Path, limits: GateLimits) -> dict[str, Any]:
    from hdmap.lab.bench.accuracy import score
    from hdmap.lab.sim.truth import map_objects
    from hdmap.store.memory import MemoryMapStore

    world = load_world(sim_dir)
    bundles = sorted((sim_dir / "bundles").iterdir(),
                     key=lambda p: (json.loads((p / "manifest.json").read_text())[
                         "start_time_utc"], p.name))
    out: dict[str, Any] = {}
    oracle = OraclePerception(world, load_cameras(sim_dir))
    for name, port in (("plain", oracle), ("gated", GatedPerception(oracle, limits))):
        store = MemoryMapStore(map_objects(sim_dir / "truth" / "hdmap_before.geojson"))
        results = [pl.process_bundle(b, port, store) for b in bundles]
        out[name] = score(world, store.all_objects(), results, 2.0)
        if isinstance(port, GatedPerception):
            out["gate_counts"] = dict(sorted(port.counts.items()))
    out["sessions"] = len(bundles)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, help="a directory written by hdmap sim")
    ap.add_argument("--sessions", type=int, default=2)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--perception", choices=["oracle", "onnx"], default="oracle")
    ap.add_argument("--accuracy", action="store_true",
                    help="map-update scores with and without the gates (oracle)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    if a.accuracy and a.data is not None:
        print(json.dumps(accuracy(a.data, GateLimits()), indent=None if a.json else 2))
        return
    if a.data is not None:
        out = run(a.data, GateLimits(), a.perception)
    else:
        from hdmap.lab.sim.session import SimOptions
        from hdmap.lab.sim.world import WorldSpec
        from hdmap.lab.sim.write import simulate

        with tempfile.TemporaryDirectory(prefix="hdmap-gates-") as tmp:
            simulate(Path(tmp), SimOptions(sessions=a.sessions, seed=a.seed,
                                           duration_s=a.duration,
                                           render=a.perception == "onnx", fps=10.0,
                                           train_every=0), WorldSpec(seed=a.seed))
            out = run(Path(tmp), GateLimits(), a.perception)
    if a.json:
        print(json.dumps(out))
        return
    print(f"{'class':30s} {'true':>6s} {'dropped%':>9s} {'false':>6s} {'f.dropped':>9s}  "
          "height above road p1/p50/p99 (m)")
    for c, r in out["classes"].items():
        print(f"{c:30s} {r['true']:6d} {r['true_dropped_pct']:9.2f} {r['false']:6d} "
              f"{r['false_dropped']:9d}  {r['height_m_p1_p50_p99']}")
    print(f"{out['perception']}: true detections dropped: {out['true_dropped_pct']} % of "
          f"{out['true']}; false detections dropped: {out['false_dropped_pct']} % of "
          f"{out['false']}")
    print("reasons:", out["reasons"])


if __name__ == "__main__":
    main()
