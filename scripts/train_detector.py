"""Train the reference detector (YOLOv5-style, 12 classes) on the simulator's training export.

Usage: python scripts/train_detector.py --data DIR [DIR ...] --out CKPT [--epochs E]
       [--steps N] [--batch B] [--size 512x288] [--seed S] [--threads T]
DIR is a directory written by ``hdmap sim`` (its ``train/``). CPU, seeded: the same data,
seed and thread count give the same weights. ``--steps`` stops early (the tests' smoke run).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hdmap.mapping.types import CLASSES
from training.common import batches, initialise, optimiser, start
from training.data import load_detection
from training.detloss import loss
from training.nets import YoloS


def main() -> None:
    run = start(__doc__, epochs=12, batch=16, size="512x288", lr=2e-3)
    w = run.width
    data = [load_detection(s, run.width, run.height) for s in run.items]
    imgs = np.stack([(x * 255).astype(np.uint8) for x, _ in data])
    labels = [t for _, t in data]
    model = YoloS(len(CLASSES))
    initialise(model, run)
    opt, sched = optimiser(model, run, weight_decay=5e-4)
    model.train()
    t0 = time.time()
    for step, idx in batches(run):
        x = torch.from_numpy(imgs[idx].astype(np.float32) / 255.0)
        tg = [torch.from_numpy(labels[i].copy()) for i in idx]
        for k in np.flatnonzero(run.rng.random(len(idx)) < 0.5):  # horizontal flips
            x[k] = x[k].flip(-1)
            if len(tg[k]):
                tg[k][:, 1] = w - tg[k][:, 1]
        x = x * float(run.rng.uniform(0.7, 1.3))  # brightness
        lt, parts = loss(model(x.clamp(0, 1)), tg, len(CLASSES))  # type: ignore[arg-type]
        opt.zero_grad()
        lt.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
        sched.step()
        if step % 20 == 0 or step == run.total:
            print(f"step {step}/{run.total} loss {float(lt):.3f} box {parts['box']:.3f} "
                  f"obj {parts['obj']:.4f} cls {parts['cls']:.4f} {time.time() - t0:.0f}s",
                  flush=True)
    run.args.out.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"state_dict": model.state_dict(), "size": (run.width, run.height),
                "classes": list(CLASSES), "seed": run.args.seed, "steps": run.total},
               run.args.out)
    print(f"saved {run.args.out}")


if __name__ == "__main__":
    main()
