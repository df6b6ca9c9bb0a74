"""Benchmark matching: 100,000 observations against 1,000,000 map objects (KD-tree per class),
its growth when the map doubles, and a brute-force baseline on a small case.

Usage: python scripts/bench_matching.py [--json]
The index is built once per map (as a store would keep it); its build time is printed apart.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from hdmap.mapping.match import MapIndex
from hdmap.mapping.types import CLASSES, Params

ORIGIN = np.array([51.0466, -114.0719, 1048.0])


def _map_enu(n: int, side_m: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    enu = np.column_stack([rng.uniform(0, side_m, n), rng.uniform(0, side_m, n), np.zeros(n)])
    return enu, rng.integers(0, len(CLASSES), n)


def _index(enu: np.ndarray, cls: np.ndarray) -> MapIndex:
    # build from ENU directly (llh round trip costs seconds for a million objects)
    ids = np.array([f"o{i}" for i in range(len(enu))])
    return MapIndex.from_enu(ids, np.array(CLASSES)[cls], enu, ORIGIN)


def _time_match(index: MapIndex, obs: np.ndarray, ocls: np.ndarray, params: Params) -> float:
    best = np.inf
    for _ in range(3):
        t = time.perf_counter()
        for k, name in enumerate(CLASSES):
            m = ocls == k
            index.match_enu(name, obs[m], params.match_radius(name))
        best = min(best, time.perf_counter() - t)
    return best


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--map", type=int, default=1_000_000)
    ap.add_argument("--obs", type=int, default=100_000)
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    params = Params()
    # a 10 km x 10 km city at street density; the doubled map adds a second such city area
    # beside it (maps grow by area, not by density), observations stay in the first
    side = 10_000.0
    enu, cls = _map_enu(a.map, side, rng)
    enu2, cls2 = _map_enu(a.map, side, rng)
    enu2[:, 0] += side
    pick = rng.integers(0, a.map, a.obs)
    obs = enu[pick] + rng.normal(0, 1.0, (a.obs, 3)) * [1, 1, 0]
    ocls = cls[pick]
    t = time.perf_counter()
    index = _index(enu, cls)
    build = time.perf_counter() - t
    seconds = _time_match(index, obs, ocls, params)
    big = _index(np.vstack([enu, enu2]), np.concatenate([cls, cls2]))
    seconds_2x = _time_match(big, obs, ocls, params)
    # brute force vs KD-tree on a small case, same inputs
    n_small, m_small = 2_000, 20_000
    s_enu, s_cls = enu[:m_small], cls[:m_small]
    s_pick = rng.integers(0, m_small, n_small)
    s_obs = s_enu[s_pick] + rng.normal(0, 1.0, (n_small, 3)) * [1, 1, 0]
    s_ocls = s_cls[s_pick]
    t = time.perf_counter()
    brute = np.full(n_small, -1)
    for i in range(n_small):
        d = np.linalg.norm(s_enu - s_obs[i], axis=1)
        d[s_cls != s_ocls[i]] = np.inf
        j = int(np.argmin(d))
        brute[i] = j if d[j] <= params.match_radius(CLASSES[s_ocls[i]]) else -1
    t_brute = time.perf_counter() - t
    small_index = _index(s_enu, s_cls)
    t_tree = _time_match(small_index, s_obs, s_ocls, params)
    tree_ids = [small_index.match_enu(CLASSES[c], s_obs[i:i + 1], params.match_radius(
        CLASSES[c]))[0][0] for i, c in enumerate(s_ocls[:200])]
    assert tree_ids == [f"o{j}" if j >= 0 else "" for j in brute[:200]], "tree != brute force"
    out = {"seconds": round(seconds, 4), "seconds_map_doubled": round(seconds_2x, 4),
           "growth_ratio": round(seconds_2x / seconds, 3), "index_build_s": round(build, 3),
           "speedup_vs_bruteforce": round(t_brute / t_tree, 1),
           "observations": a.obs, "map_objects": a.map}
    print(json.dumps(out) if a.json else "\n".join(f"{k:>22}: {v}" for k, v in out.items()))


if __name__ == "__main__":
    main()
