"""Benchmark the simulator's rasteriser: frames per second at 640x360 on one core, for each
light and weather, along a simulated drive (RGB, depth and id buffers, post-processing).

Usage: python scripts/bench_render.py [--frames N] [--width W] [--height H] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from hdmap.lab.sim.drive import make_phone, plan_route, trajectory
from hdmap.lab.sim.render import Look, Renderer
from hdmap.lab.sim.world import build_world


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=360)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    world = build_world()
    rng = np.random.default_rng(0)
    phone = make_phone(rng, 0, a.width, a.height)
    route = plan_route(world, rng, 600.0, {})
    t = np.arange(a.frames, dtype=np.int64) * 33_333_333
    traj = trajectory(route, phone, 0, t)
    out: dict[str, object] = {"width": a.width, "height": a.height, "frames": a.frames}
    for look in (Look("day", "clear"), Look("dusk", "fog"), Look("night", "rain")):
        r = Renderer(world, phone.K(), a.width, a.height, look)
        r.render(traj.enu[0], traj.enu_from_camera[0])  # compile / load the kernel
        t0 = time.perf_counter()
        for i in range(a.frames):
            r.render(traj.enu[i], traj.enu_from_camera[i])
        fps = a.frames / (time.perf_counter() - t0)
        out[f"fps_{look.condition}_{look.weather}"] = round(fps, 1)
    out["fps_min"] = min(v for k, v in out.items() if k.startswith("fps_"))  # type: ignore[type-var]
    out["triangles"] = len(Renderer(world, phone.K(), a.width, a.height).mesh.triangles)
    if a.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:>22}: {v}")


if __name__ == "__main__":
    main()
