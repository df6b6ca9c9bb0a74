"""Train the reference depth network (NeW-CRFs-style) on the simulator's depth maps.

Usage: python scripts/train_depth.py --data DIR [DIR ...] --out CKPT [--epochs E]
       [--steps N] [--batch B] [--size 320x192] [--seed S] [--threads T]
Loss: scale-invariant log error (SILog, as NeW CRFs) on pixels with depth in 0.2-80 m.
CPU, seeded. ``--steps`` stops early (the tests' smoke run).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from training.data import load_depth, samples
from training.nets import CrfDepth


def silog(pred: torch.Tensor, gt: torch.Tensor, lam: float = 0.85) -> torch.Tensor:
    m = (gt > 0.2) & (gt < 80.0)
    g = torch.log(pred[m].clamp_min(1e-3)) - torch.log(gt[m])
    return 10.0 * torch.sqrt((g**2).mean() - lam * g.mean() ** 2 + 1e-8)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", type=Path, nargs="+", required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--steps", type=int, default=0)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--size", default="320x192")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    torch.manual_seed(a.seed)
    torch.set_num_threads(a.threads)
    rng = np.random.default_rng(a.seed)
    w, h = (int(v) for v in a.size.split("x"))
    items = [s for d in a.data for s in samples(d / "train")]
    print(f"{len(items)} training images at {w}x{h}", flush=True)
    pairs = [load_depth(s, w, h) for s in items]
    imgs = np.stack([(x * 255).astype(np.uint8) for x, _ in pairs])
    depths = np.stack([d for _, d in pairs])
    model = CrfDepth()
    total = a.steps or a.epochs * max(1, len(items) // a.batch)
    opt = torch.optim.AdamW(model.parameters(), lr=a.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=a.lr, total_steps=total,
                                                pct_start=0.1)
    model.train()
    t0, step = time.time(), 0
    while step < total:
        order = rng.permutation(len(items))
        for start in range(0, len(order) - a.batch + 1, a.batch):
            idx = order[start:start + a.batch]
            x = torch.from_numpy(imgs[idx].astype(np.float32) / 255.0)
            d = torch.from_numpy(depths[idx])
            if rng.random() < 0.5:
                x, d = x.flip(-1), d.flip(-1)
            x = (x * float(rng.uniform(0.7, 1.3))).clamp(0, 1)
            lt = silog(model(x)[:, 0], d)
            opt.zero_grad()
            lt.backward()
            opt.step()
            sched.step()
            step += 1
            if step % 20 == 0 or step == total:
                print(f"step {step}/{total} silog {float(lt.detach()):.3f} "
                      f"{time.time() - t0:.0f}s", flush=True)
            if step >= total:
                break
    a.out.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"state_dict": model.state_dict(), "size": (w, h), "seed": a.seed,
                "steps": total, "max_depth": model.max_depth}, a.out)
    print(f"saved {a.out}")


if __name__ == "__main__":
    main()
