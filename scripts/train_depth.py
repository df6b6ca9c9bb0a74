"""Train the reference depth network (NeW-CRFs-style) on the simulator's depth maps.

Usage: python scripts/train_depth.py --data DIR [DIR ...] --out CKPT [--epochs E]
       [--steps N] [--batch B] [--size 384x224] [--seed S] [--threads T] [--fp32]
Loss: scale-invariant log error (SILog, as NeW CRFs) on pixels with depth in 0.2-80 m.
The saved weights are the exponential moving average. CPU, seeded. ``--steps`` stops early
(the tests' smoke run).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from training.common import (
    Ema,
    as_input,
    autocast,
    batches,
    initialise,
    optimiser,
    start,
    take_step,
)
from training.data import load_depth
from training.nets import CrfDepth


def silog(pred: torch.Tensor, gt: torch.Tensor, lam: float = 0.85) -> torch.Tensor:
    m = (gt > 0.2) & (gt < 80.0)
    g = torch.log(pred[m].clamp_min(1e-3)) - torch.log(gt[m])
    return 10.0 * torch.sqrt((g**2).mean() - lam * g.mean() ** 2 + 1e-8)


def main() -> None:
    run = start(__doc__, epochs=14, batch=8, size="384x224", lr=1e-3)
    n = len(run.items)
    imgs = np.empty((n, run.height, run.width, 3), np.uint8)  # RGB, filled in place
    depths = np.empty((n, run.height, run.width), np.float32)
    for k, s in enumerate(run.items):
        imgs[k], depths[k] = load_depth(s, run.width, run.height)
    model = CrfDepth().to(memory_format=torch.channels_last)
    initialise(model, run)
    ema = Ema(model)
    opt, sched = optimiser(model, run, weight_decay=1e-4)
    model.train()
    t0 = time.time()
    for step, idx in batches(run):
        x = as_input(imgs[idx])
        d = torch.from_numpy(depths[idx])
        if run.rng.random() < 0.5:
            x, d = x.flip(-1), d.flip(-1)
        x = (x * float(run.rng.uniform(0.7, 1.3))).clamp(0, 1)
        with autocast(run):
            pred = model(x)
        lt = silog(pred.float()[:, 0], d)
        take_step(model, lt, opt, sched, ema)
        if step % 20 == 0 or step == run.total:
            print(f"step {step}/{run.total} silog {float(lt.detach()):.3f} "
                  f"{time.time() - t0:.0f}s", flush=True)
    run.args.out.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"state_dict": ema.model.state_dict(), "size": (run.width, run.height),
                "seed": run.args.seed, "steps": run.total, "max_depth": model.max_depth},
               run.args.out)
    print(f"saved {run.args.out} (EMA weights) after {time.time() - t0:.0f}s")


if __name__ == "__main__":
    main()
