"""Train the reference detector (YOLOv5-style, 12 classes) on the simulator's training export.

Usage: python scripts/train_detector.py --data DIR [DIR ...] --out CKPT [--epochs E]
       [--steps N] [--batch B] [--size 512x288] [--seed S] [--threads T]
DIR is a directory written by ``hdmap sim`` (its ``train/``). CPU, seeded: the same data,
seed and thread count give the same weights. ``--steps`` stops early (the tests' smoke run).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hdmap.mapping.types import CLASSES
from training.data import load_detection, samples
from training.detloss import loss
from training.nets import YoloS


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", type=Path, nargs="+", required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--steps", type=int, default=0)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--size", default="512x288")
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    torch.manual_seed(a.seed)
    torch.set_num_threads(a.threads)
    rng = np.random.default_rng(a.seed)
    w, h = (int(v) for v in a.size.split("x"))
    items = [s for d in a.data for s in samples(d / "train")]
    print(f"{len(items)} training images at {w}x{h}", flush=True)
    data = [load_detection(s, w, h) for s in items]
    imgs = np.stack([(x * 255).astype(np.uint8) for x, _ in data])
    labels = [t for _, t in data]
    model = YoloS(len(CLASSES))
    steps_per_epoch = max(1, len(items) // a.batch)
    total = a.steps or a.epochs * steps_per_epoch
    opt = torch.optim.AdamW(model.parameters(), lr=a.lr, weight_decay=5e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=a.lr, total_steps=total,
                                                pct_start=0.1)
    model.train()
    t0, step = time.time(), 0
    while step < total:
        order = rng.permutation(len(items))
        for start in range(0, len(order) - a.batch + 1, a.batch):
            idx = order[start:start + a.batch]
            x = torch.from_numpy(imgs[idx].astype(np.float32) / 255.0)
            tg = [torch.from_numpy(labels[i].copy()) for i in idx]
            flip = rng.random(len(idx)) < 0.5
            for k in np.flatnonzero(flip):
                x[k] = x[k].flip(-1)
                if len(tg[k]):
                    tg[k][:, 1] = w - tg[k][:, 1]
            x = x * float(rng.uniform(0.7, 1.3))  # brightness
            lt, parts = loss(model(x.clamp(0, 1)), tg, len(CLASSES))  # type: ignore[arg-type]
            opt.zero_grad()
            lt.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            opt.step()
            sched.step()
            step += 1
            if step % 20 == 0 or step == total:
                print(f"step {step}/{total} loss {float(lt):.3f} box {parts['box']:.3f} "
                      f"obj {parts['obj']:.4f} cls {parts['cls']:.4f} "
                      f"{time.time() - t0:.0f}s", flush=True)
            if step >= total:
                break
    a.out.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"state_dict": model.state_dict(), "size": (w, h), "classes": list(CLASSES),
                "seed": a.seed, "steps": total}, a.out)
    print(f"saved {a.out}")


if __name__ == "__main__":
    main()
