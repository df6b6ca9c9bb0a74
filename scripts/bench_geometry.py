"""Benchmark ``hdmap.geo.locate``: points per second, and the ratio to a per-point loop over
pymap3d measured in the same run.

Usage: python scripts/bench_geometry.py [--points N] [--json]
Each detection carries its own frame pose ((N, 3, 3) rotation, (N, 3) origin), as in the
pipeline. Runs on one core (BLAS threads pinned to 1).
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np
import pymap3d as pm

from hdmap.geo import locate
from hdmap.geo.rotations import rot_z


def _inputs(n: int, seed: int = 0) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    px = rng.uniform(0, 640, (n, 2))
    z = rng.uniform(0.2, 80, n)
    K = np.array([[500.0, 0, 320], [0, 500.0, 180], [0, 0, 1]])
    base = np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]])
    R = rot_z(rng.uniform(0, 2 * np.pi, n)) @ base
    o = np.column_stack([51.04 + rng.uniform(0, 0.01, n), -114.07 + rng.uniform(0, 0.01, n),
                         np.full(n, 1045.0)])
    return px, z, K, R, o


def _loop(px: np.ndarray, z: np.ndarray, K: np.ndarray, R: np.ndarray, o: np.ndarray) -> None:
    for i in range(len(z)):
        cam = np.array([(px[i, 0] - K[0, 2]) * z[i] / K[0, 0],
                        (px[i, 1] - K[1, 2]) * z[i] / K[1, 1], z[i]])
        n, e, d = R[i] @ cam
        pm.ned2geodetic(n, e, d, o[i, 0], o[i, 1], o[i, 2])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=2_000_000)
    ap.add_argument("--loop-points", type=int, default=5_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    args = _inputs(a.points)
    locate(*_inputs(10, seed=2))  # warm-up: compiles (or loads) the numba kernel
    best = min(_timed(lambda: locate(*args)) for _ in range(a.repeats))
    small = _inputs(a.loop_points, seed=1)
    loop = _timed(lambda: _loop(*small))
    vec_small = min(_timed(lambda: locate(*small)) for _ in range(a.repeats))
    out = {
        "points": a.points,
        "seconds": round(best, 4),
        "points_per_s": round(a.points / best),
        "loop_points_per_s": round(a.loop_points / loop),
        "ratio_vs_loop": round((a.points / best) / (a.loop_points / loop), 1),
        "ratio_vs_loop_same_n": round(loop / vec_small, 1),
    }
    if a.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:>22}: {v}")


def _timed(fn: object) -> float:
    t = time.perf_counter()
    fn()  # type: ignore[operator]
    return time.perf_counter() - t


if __name__ == "__main__":
    main()
