"""Delete rules side by side on a scene with known truth: the paper's rule (every object in
the region collects a miss), ours (only objects the session could see; four misses delete) and
the existence estimate (each facing pass weighed by how likely it was to see the object).

A 2 km street with 400 surveyed posts 8 m either side of the road; 20 were removed. Each
session drives a random 300 m stretch in day (60 %), dusk (25 %) or night (15 %) light and
observes each present post it faces with probability 0.9 (whatever the light; 1 m position
noise). A post is faced in the keyframes (one a metre) from 30 m ahead until it leaves the
image (off axis by more than the 0.6 rad half field of view).

Reported per K sessions and rule: deletes, precision, recall; and the curve of facing passes
needed: of the removed posts, how many were deleted by the time n sessions had faced them
(n = 1..10).
Usage: python scripts/bench_delete_rule.py [--sessions K ...] [--json]
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from typing import Any

import numpy as np

from hdmap.geo.geodesy import geodetic_from_enu
from hdmap.mapping import MapObject, Observation, Params, SessionEvidence, update
from hdmap.mapping.existence import Pass
from hdmap.mapping.types import Candidate

ORIGIN = np.array([51.0466, -114.0719, 1048.0])
RULES = ("visible", "region", "evidence")
SIDE_M, RANGE_M, HALF_FOV_RAD = 8.0, 30.0, 0.6


def _t(v: np.ndarray) -> tuple[float, float, float]:
    return float(v[0]), float(v[1]), float(v[2])


def _pass(light: str) -> Pass:
    z = np.arange(RANGE_M, 0.0, -1.0)
    off = np.arctan2(SIDE_M, z)
    keep = off < HALF_FOV_RAD
    return Pass(tuple(z[keep].tolist()), tuple(off[keep].tolist()), HALF_FOV_RAD, light)


def scene(k: int, seed: int = 0) -> tuple[list[MapObject], set[str], list[SessionEvidence]]:
    rng = np.random.default_rng(seed)
    light_rng = np.random.default_rng([seed, 1])  # apart, so the scene is the one it was
    x = np.sort(rng.uniform(0, 2000, 400))
    side = rng.choice([-SIDE_M, SIDE_M], 400)
    llh = geodetic_from_enu(np.column_stack([x, side, np.zeros(400)]), ORIGIN)
    objs = [MapObject(f"o{i}", "post", _t(llh[i])) for i in range(400)]
    removed = {f"o{i}" for i in rng.choice(400, 20, replace=False)}
    evidence = []
    for s in range(k):
        start = rng.uniform(0, 1700)
        light = str(light_rng.choice(["day", "dusk", "night"], p=[0.6, 0.25, 0.15]))
        in_view = [i for i in range(400) if start <= x[i] <= start + 300]
        obs = []
        for i in in_view:
            if f"o{i}" in removed or rng.random() > 0.9:
                continue
            e = np.array([x[i], side[i], 0.0]) + rng.normal(0, 1.0, 3) * [1, 1, 0]
            p = _t(geodetic_from_enu(e, ORIGIN))
            obs.append(Observation(f"s{s}:post:{i}", f"s{s}", "dev", 1000 + s, "post", p))
        faced = frozenset(f"o{i}" for i in in_view)
        evidence.append(SessionEvidence(f"s{s}", 1000 + s, tuple(obs), faced,
                                        passes=dict.fromkeys(sorted(faced), _pass(light))))
    return objs, removed, evidence


def run_rule(objs: Sequence[MapObject], evidence: Sequence[SessionEvidence], rule: str
             ) -> tuple[list[MapObject], dict[str, int]]:
    """Fold ``update`` over the sessions in recording order (as ``replay`` does); returns the
    final objects and, per object deleted at some point, the facing passes it had then."""
    params = Params(delete_rule=rule)  # type: ignore[arg-type]
    objects, cands = list(objs), list[Candidate]()
    passes_at_delete: dict[str, int] = {}
    for ev in sorted(evidence, key=lambda e: (e.t_ns, e.session_id)):
        seen = ev.passes if rule == "evidence" else ev.visible_ids
        step = update(objects, cands, ev.observations, seen, params, session_id=ev.session_id)
        objects, cands = step.objects, step.candidates
        for oid in step.deletes:
            o = next(o for o in objects if o.object_id == oid)
            passes_at_delete.setdefault(oid, len(o.missed_by | o.seen_by))
    return objects, passes_at_delete


def measure(ks: Sequence[int], seed: int = 0) -> dict[str, Any]:
    rows, curve = [], []
    for k in ks:
        objs, removed, evidence = scene(k, seed)
        for rule in RULES:
            final, at_delete = run_rule(objs, evidence, rule)
            base = {o.object_id for o in objs}
            deletes = {o.object_id for o in final
                       if o.status == "deleted" and o.object_id in base}
            tp = len(deletes & removed)
            rows.append({"k": k, "delete_rule": rule, "deletes": len(deletes),
                         "delete_precision": round(tp / len(deletes), 3) if deletes else None,
                         "delete_recall": round(tp / len(removed), 3)})
            if k == max(ks):
                faced = {oid: sum(oid in ev.visible_ids for ev in evidence) for oid in removed}
                curve.append({"delete_rule": rule, "k_max": k, "passes": list(range(1, 11)),
                              "removed_deleted": [sum(1 for oid in removed
                                                      if at_delete.get(oid, 99) <= n)
                                                  for n in range(1, 11)],
                              "removed_faced": [sum(1 for oid in removed if faced[oid] >= n)
                                                for n in range(1, 11)]})
    return {"rows": rows, "passes_needed": curve}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sessions", type=int, nargs="+", default=[10, 30, 60])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    out = measure(a.sessions, a.seed)
    if a.json:
        print(json.dumps(out))
        return
    print(f"{'k':>4} {'rule':>9} {'deletes':>8} {'precision':>10} {'recall':>7}")
    for r in out["rows"]:
        print(f"{r['k']:>4} {r['delete_rule']:>9} {r['deletes']:>8} "
              f"{r['delete_precision']!s:>10} {r['delete_recall']:>7}")
    c0 = out["passes_needed"][0]
    print(f"\nremoved posts deleted once n sessions had faced them (K = {c0['k_max']}; "
          "faced: how many were faced n times at all)")
    print(f"{'n':>4} {'faced':>6} " + " ".join(f"{c['delete_rule']:>9}"
                                              for c in out["passes_needed"]))
    for i, n in enumerate(c0["passes"]):
        print(f"{n:>4} {c0['removed_faced'][i]:>6} " + " ".join(
            f"{c['removed_deleted'][i]:>9}" for c in out["passes_needed"]))


if __name__ == "__main__":
    main()
