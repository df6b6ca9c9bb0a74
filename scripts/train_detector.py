"""Train the reference detector (YOLOv5-style, 12 classes) on the simulator's training export.

Usage: python scripts/train_detector.py --data DIR [DIR ...] --out CKPT [--epochs E]
       [--steps N] [--batch B] [--size 640x384] [--warm-size 512x288] [--warm-fraction F]
       [--seed S] [--threads T] [--fp32] [--box-loss ciou|giou] [--level-margin M]
       [--level-by area|long] [--repeat-threshold T]
DIR is a directory written by ``hdmap sim`` (its ``train/``). Progressive resizing: the first
``--warm-fraction`` of the steps run at ``--warm-size`` (cheaper), the rest at ``--size``,
the input the model is exported with (640x384 holds a 640x360 frame at scale 1). Images
holding rare classes are repeated (repeat factor sampling); ``--epochs`` still counts the
number of images, so repeats change what a step sees, not how many steps run. The saved
weights are the exponential moving average. CPU, seeded: the same data, seed and thread
count give the same weights. ``--steps`` stops early (the tests' smoke run).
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
from training.common import (
    Ema,
    as_input,
    autocast,
    batches,
    initialise,
    optimiser,
    repeat_factors,
    start,
    take_step,
)
from training.data import letterboxed, read_detection
from training.detloss import loss
from training.nets import YoloS


def _args(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--warm-size", default="512x288", help="input WxH of the first steps")
    ap.add_argument("--warm-fraction", type=float, default=0.6,
                    help="share of the steps at --warm-size (0: all at --size)")
    ap.add_argument("--box-loss", choices=("ciou", "giou"), default="ciou")
    ap.add_argument("--level-margin", type=float, default=1.5,
                    help="a box within this factor of a level's size boundary trains both "
                         "levels (1: one level)")
    ap.add_argument("--level-by", choices=("area", "long"), default="long",
                    help="a box's size for its level: sqrt(w h) or the longer side")
    ap.add_argument("--repeat-threshold", type=float, default=0.3,
                    help="repeat factor sampling: images with classes seen in fewer than "
                         "this fraction of images are repeated (0: off)")


def _size(text: str) -> tuple[int, int]:
    w, h = (int(v) for v in text.split("x"))
    return w, h


def main() -> None:
    run = start(__doc__, epochs=14, batch=16, size="640x384", lr=2e-3, extra=_args)
    sizes = [(run.width, run.height)]
    warm_steps = int(run.args.warm_fraction * run.total)
    if warm_steps:
        sizes.insert(0, _size(run.args.warm_size))
    # per size: (N, H, W, 3) RGB uint8 images, filled in place, and labels in input px
    arrays = {wh: np.empty((len(run.items), wh[1], wh[0], 3), np.uint8) for wh in sizes}
    labels: dict[tuple[int, int], list[np.ndarray]] = {wh: [] for wh in sizes}
    for n, s in enumerate(run.items):
        bgr, rows = read_detection(s)
        for wh in sizes:
            arrays[wh][n], lab = letterboxed(bgr, rows, *wh)
            labels[wh].append(lab)
    repeats = repeat_factors([lab[:, 0] for lab in labels[sizes[-1]]],
                             run.args.repeat_threshold)
    print(f"repeat factors: mean {repeats.mean():.2f}, max {repeats.max():.2f}", flush=True)
    model = YoloS(len(CLASSES)).to(memory_format=torch.channels_last)
    initialise(model, run)
    ema = Ema(model)
    opt, sched = optimiser(model, run, weight_decay=5e-4)
    model.train()
    t0 = time.time()
    for step, idx in batches(run, repeats):
        wh = sizes[0] if step <= warm_steps else sizes[-1]
        x = as_input(arrays[wh][idx])
        tg = [torch.from_numpy(labels[wh][i].copy()) for i in idx]
        for k in np.flatnonzero(run.rng.random(len(idx)) < 0.5):  # horizontal flips
            x[k] = x[k].flip(-1)
            if len(tg[k]):
                tg[k][:, 1] = wh[0] - tg[k][:, 1]
        x = x * float(run.rng.uniform(0.7, 1.3))  # brightness
        with autocast(run):
            outs = model(x.clamp(0, 1))
        lt, parts = loss([o.float() for o in outs], tg, len(CLASSES),  # type: ignore[union-attr]
                         box=run.args.box_loss, level_margin=run.args.level_margin,
                         level_by=run.args.level_by)
        take_step(model, lt, opt, sched, ema, clip=10.0)
        if step == 1 or step % 20 == 0 or step == run.total:
            print(f"step {step}/{run.total} {wh[0]}x{wh[1]} loss {float(lt.detach()):.3f} "
                  f"box {parts['box']:.3f} obj {parts['obj']:.4f} cls {parts['cls']:.4f} "
                  f"{time.time() - t0:.0f}s", flush=True)
    run.args.out.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"state_dict": ema.model.state_dict(), "size": (run.width, run.height),
                "classes": list(CLASSES), "seed": run.args.seed, "steps": run.total},
               run.args.out)
    print(f"saved {run.args.out} (EMA weights) after {time.time() - t0:.0f}s")


if __name__ == "__main__":
    main()
