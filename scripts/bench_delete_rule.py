"""Delete rules side by side on a scene with known truth: the paper's rule (every object in
the region collects a miss) against ours (only objects the session could see).

A 2 km street with 400 surveyed objects; 20 were removed. Each session drives a random 300 m
stretch and detects each present object in view with probability 0.9.
Usage: python scripts/bench_delete_rule.py [--sessions K] [--json]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from hdmap.geo.geodesy import geodetic_from_enu
from hdmap.mapping import MapObject, Observation, Params, SessionEvidence, replay

ORIGIN = np.array([51.0466, -114.0719, 1048.0])


def _t(v: np.ndarray) -> tuple[float, float, float]:
    return float(v[0]), float(v[1]), float(v[2])


def scene(k: int, seed: int = 0) -> tuple[list[MapObject], set[str], list[SessionEvidence]]:
    rng = np.random.default_rng(seed)
    x = np.sort(rng.uniform(0, 2000, 400))
    side = rng.choice([-8.0, 8.0], 400)
    llh = geodetic_from_enu(np.column_stack([x, side, np.zeros(400)]), ORIGIN)
    objs = [MapObject(f"o{i}", "post", _t(llh[i])) for i in range(400)]
    removed = {f"o{i}" for i in rng.choice(400, 20, replace=False)}
    evidence = []
    for s in range(k):
        start = rng.uniform(0, 1700)
        in_view = [i for i in range(400) if start <= x[i] <= start + 300]
        obs = []
        for i in in_view:
            if f"o{i}" in removed or rng.random() > 0.9:
                continue
            e = np.array([x[i], side[i], 0.0]) + rng.normal(0, 1.0, 3) * [1, 1, 0]
            p = _t(geodetic_from_enu(e, ORIGIN))
            obs.append(Observation(f"s{s}:post:{i}", f"s{s}", "dev", 1000 + s, "post", p))
        evidence.append(SessionEvidence(f"s{s}", 1000 + s, tuple(obs),
                                        frozenset(f"o{i}" for i in in_view)))
    return objs, removed, evidence


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sessions", type=int, nargs="+", default=[10, 30, 60])
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    rows = []
    for k in a.sessions:
        objs, removed, evidence = scene(k)
        for rule in ("visible", "region"):
            params = Params(delete_rule="visible" if rule == "visible" else "region")
            d = replay(objs, evidence, params)
            tp = len(set(d.deletes) & removed)
            rows.append({"k": k, "delete_rule": rule, "deletes": len(d.deletes),
                         "delete_precision": round(tp / len(d.deletes), 3) if d.deletes else None,
                         "delete_recall": round(tp / len(removed), 3)})
    if a.json:
        print(json.dumps({"rows": rows}))
        return
    print(f"{'k':>4} {'rule':>8} {'deletes':>8} {'precision':>10} {'recall':>7}")
    for r in rows:
        print(f"{r['k']:>4} {r['delete_rule']:>8} {r['deletes']:>8} "
              f"{r['delete_precision']!s:>10} {r['delete_recall']:>7}")


if __name__ == "__main__":
    main()
