"""The plausibility gates (hdmap.mapping.gates) on simulated drives with oracle perception:
what fraction of each class's located detections they drop, for the oracle's true objects and
for its planted false positives (16 x 16 px boxes at random places and depths 2-60 m).

The detections are located exactly as hdmap.pipeline does (its keyframes, usable-detection
filter and locate; the pipeline is not changed).
Usage: python scripts/bench_gates.py [--data SIM_DIR] [--sessions 2] [--duration 30] [--json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from hdmap import pipeline as pl
from hdmap.bundle.validate import read_session
from hdmap.geo.geodesy import enu_from_geodetic
from hdmap.geo.poses import frame_poses
from hdmap.mapping.gates import GateLimits, gate_detections, measure
from hdmap.sim.oracle import OraclePerception
from hdmap.sim.truth import load_cameras, load_world

FP_PX = 16.0  # the oracle's false positives are 16 x 16 px boxes


def run(sim_dir: Path, limits: GateLimits) -> dict[str, Any]:
    world = load_world(sim_dir)
    port = OraclePerception(world, load_cameras(sim_dir))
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
        det = pl._usable_detections(port.detect(s, keys), opts)
        llh = pl._locate(s, poses, det)
        k = s.intrinsics
        assert k is not None
        cam = s.manifest.get("camera")
        height = float(cam.get("height_m", 1.4)) if isinstance(cam, dict) else 1.4
        args = (det, llh, poses.position_llh[det.frame], k.K, poses.position_llh[keys])
        keep, counts = gate_detections(*args, limits=limits, camera_height_m=height,
                                       image_wh=(k.width, k.height))
        m = measure(*args, camera_height_m=height, image_wh=(k.width, k.height))
        w = det.box_xyxy[:, 2] - det.box_xyxy[:, 0]
        h = det.box_xyxy[:, 3] - det.box_xyxy[:, 1]
        fp = np.isclose(w, FP_PX, atol=1e-9) & np.isclose(h, FP_PX, atol=1e-9)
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
    return {"classes": dict(sorted(per.items())), "reasons": dict(sorted(reasons.items())),
            "true": t, "true_dropped_pct": round(100 * td / max(t, 1), 3),
            "false": f, "false_dropped_pct": round(100 * fd / max(f, 1), 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, help="a directory written by hdmap sim")
    ap.add_argument("--sessions", type=int, default=2)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    if a.data is not None:
        out = run(a.data, GateLimits())
    else:
        from hdmap.sim.session import SimOptions
        from hdmap.sim.world import WorldSpec
        from hdmap.sim.write import simulate

        with tempfile.TemporaryDirectory(prefix="hdmap-gates-") as tmp:
            simulate(Path(tmp), SimOptions(sessions=a.sessions, seed=a.seed,
                                           duration_s=a.duration, render=False),
                     WorldSpec(seed=a.seed))
            out = run(Path(tmp), GateLimits())
    if a.json:
        print(json.dumps(out))
        return
    print(f"{'class':30s} {'true':>6s} {'dropped%':>9s} {'false':>6s} {'f.dropped':>9s}  "
          "height above road p1/p50/p99 (m)")
    for c, r in out["classes"].items():
        print(f"{c:30s} {r['true']:6d} {r['true_dropped_pct']:9.2f} {r['false']:6d} "
              f"{r['false_dropped']:9d}  {r['height_m_p1_p50_p99']}")
    print(f"true detections dropped: {out['true_dropped_pct']} % of {out['true']}; "
          f"planted false positives dropped: {out['false_dropped_pct']} % of {out['false']}")
    print("reasons:", out["reasons"])


if __name__ == "__main__":
    main()
