"""What onnxruntime's graph optimisation level and the thread count do to each bundled model
(issue 25 item 5: one of the speed levers), measured side by side in one run.

Every model in ``models/`` is opened once per (level, threads) and run on a fixed input of its
own size (random pixels, seed 0: speed does not depend on the picture); runs are interleaved
round-robin over the variants so that the machine's load falls on all of them alike. Printed
per model and variant: the median and p90 wall ms of a run, CPU ms a run (process time), and
the ratio of the median to the default (``all``, the threads hdmap uses). The outputs of every
variant are compared with the default's (max absolute difference), since a level that changed
the answers would not be a free lever.

Usage: python scripts/bench_ort_levels.py [--models DIR] [--runs N] [--threads 1 2] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort

LEVELS = {"disable": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,
          "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
          "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
          "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL}
DEFAULT = ("all", 2)  # hdmap.perception.runtime.open_session


def session(path: Path, level: str, threads: int) -> ort.InferenceSession:
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    opts.add_session_config_entry("session.inter_op.allow_spinning", "0")
    opts.graph_optimization_level = LEVELS[level]
    return ort.InferenceSession(str(path), sess_options=opts,
                                providers=["CPUExecutionProvider"])


def feed(s: ort.InferenceSession) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    out = {}
    for i in s.get_inputs():
        shape = [d if isinstance(d, int) and d > 0 else 1 for d in i.shape]
        if "float" in i.type:
            out[i.name] = rng.random(shape, dtype=np.float32)
        else:
            out[i.name] = rng.integers(0, 255, shape).astype(np.uint8 if "uint8" in i.type
                                                              else np.int32)
    return out


def bench(path: Path, runs: int, threads: list[int]) -> dict[str, Any]:
    variants = {(lv, t): session(path, lv, t) for lv in LEVELS for t in threads}
    if DEFAULT not in variants:
        variants[DEFAULT] = session(path, *DEFAULT)
    inputs = feed(variants[DEFAULT])
    ref = variants[DEFAULT].run(None, inputs)
    wall: dict[tuple[str, int], list[float]] = {k: [] for k in variants}
    cpu: dict[tuple[str, int], list[float]] = {k: [] for k in variants}
    diff: dict[tuple[str, int], float] = {}
    for k, s in variants.items():  # warm up, and the answers
        got = s.run(None, inputs)
        diff[k] = max(float(np.max(np.abs(np.asarray(a, dtype=np.float64)
                                          - np.asarray(b, dtype=np.float64))))
                      if np.asarray(a).size else 0.0 for a, b in zip(got, ref, strict=True))
    for _ in range(runs):
        for k, s in variants.items():
            t0, c0 = time.perf_counter(), time.process_time()
            s.run(None, inputs)
            wall[k].append((time.perf_counter() - t0) * 1e3)
            cpu[k].append((time.process_time() - c0) * 1e3)
    base = statistics.median(wall[DEFAULT])
    rows = []
    for k in variants:
        w = sorted(wall[k])
        rows.append({"level": k[0], "threads": k[1], "median_ms": round(statistics.median(w), 2),
                     "p90_ms": round(w[int(0.9 * (len(w) - 1))], 2),
                     "cpu_ms": round(statistics.median(cpu[k]), 2),
                     "ratio_to_default": round(statistics.median(w) / base, 3),
                     "max_abs_diff": diff[k]})
    return {"model": path.parent.name, "input": {i.name: i.shape for i in
                                                 variants[DEFAULT].get_inputs()}, "rows": rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", type=Path, default=Path(__file__).resolve().parents[1] / "models")
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    paths = sorted(a.models.glob("*/model.onnx"))
    if not paths:
        print(f"no */model.onnx under {a.models}", file=sys.stderr)
        return 2
    results = [bench(p, a.runs, a.threads) for p in paths]
    if a.json:
        print(json.dumps({"default": list(DEFAULT), "models": results}, indent=2))
        return 0
    for r in results:
        print(f"\n{r['model']}  inputs {r['input']}")
        print(f"  {'level':<9}{'thr':>4}{'median ms':>11}{'p90 ms':>9}{'cpu ms':>9}"
              f"{'x default':>11}{'max diff':>11}")
        for row in r["rows"]:
            print(f"  {row['level']:<9}{row['threads']:>4}{row['median_ms']:>11}"
                  f"{row['p90_ms']:>9}{row['cpu_ms']:>9}{row['ratio_to_default']:>11}"
                  f"{row['max_abs_diff']:>11.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
