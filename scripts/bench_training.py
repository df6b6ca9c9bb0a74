"""Training step time of the reference networks: float32 against bfloat16 autocast with
channels-last tensors, side by side in one run (forward, backward, AdamW step; random input).

Usage: python scripts/bench_training.py [--threads 1] [--repeats 3] [--json]
bfloat16 pays off on CPUs with AMX or AVX512-BF16; elsewhere it can be slower.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from training.nets import CrfDepth, YoloS

CASES = [("detector", 640, 384, 16), ("detector", 512, 288, 16), ("depth", 384, 224, 8)]


def step_s(name: str, w: int, h: int, b: int, fast: bool, repeats: int) -> float:
    torch.manual_seed(0)
    m: torch.nn.Module = YoloS(12) if name == "detector" else CrfDepth()
    x = torch.rand(b, 3, h, w)
    if fast:
        m, x = m.to(memory_format=torch.channels_last), x.contiguous(
            memory_format=torch.channels_last)
    m.train()
    opt = torch.optim.AdamW(m.parameters(), 1e-3)
    best = float("inf")
    for _ in range(repeats + 1):  # the first call warms up
        t = time.perf_counter()
        ctx = torch.autocast("cpu", dtype=torch.bfloat16) if fast else contextlib.nullcontext()
        with ctx:
            out = m(x)
        outs = out if isinstance(out, list) else [out]
        loss = sum(o.float().mean() for o in outs)
        opt.zero_grad()
        loss.backward()  # type: ignore[union-attr]
        opt.step()
        best = min(best, time.perf_counter() - t)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    rows = []
    for name, w, h, b in CASES:
        f32 = step_s(name, w, h, b, False, a.repeats)
        bf = step_s(name, w, h, b, True, a.repeats)
        rows.append({"model": name, "input": f"{w}x{h}", "batch": b, "fp32_s": round(f32, 3),
                     "bf16_channels_last_s": round(bf, 3), "speedup": round(f32 / bf, 2)})
    if a.json:
        print(json.dumps({"threads": a.threads, "rows": rows}))
        return
    for r in rows:
        print(f"{r['model']:9s} {r['input']:8s} batch {r['batch']:2d}: fp32 {r['fp32_s']:.3f} s, "
              f"bf16+channels-last {r['bf16_channels_last_s']:.3f} s, {r['speedup']:.2f}x")


if __name__ == "__main__":
    main()
