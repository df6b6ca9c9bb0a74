"""What both training scripts share: arguments, seeding, data listing, optimiser, batches,
the weight average that is exported, and the CPU speed-ups (channels-last, bfloat16)."""

from __future__ import annotations

import argparse
import contextlib
import copy
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from training.data import Sample, samples


@dataclass
class Run:
    args: argparse.Namespace
    rng: np.random.Generator
    width: int
    height: int
    items: list[Sample]
    total: int  # optimiser steps


def start(doc: str | None, epochs: int, batch: int, size: str, lr: float,
          extra: Callable[[argparse.ArgumentParser], None] | None = None) -> Run:
    """Parse the common arguments (and the script's own, through ``extra``), seed torch and
    numpy, list the training images."""
    ap = argparse.ArgumentParser(description=doc)
    if extra is not None:
        extra(ap)
    ap.add_argument("--data", type=Path, nargs="+", required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--epochs", type=int, default=epochs)
    ap.add_argument("--steps", type=int, default=0, help="stop after N steps (smoke runs)")
    ap.add_argument("--batch", type=int, default=batch)
    ap.add_argument("--size", default=size, help="model input WxH")
    ap.add_argument("--lr", type=float, default=lr)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--init", type=Path, help="start from this checkpoint (fine-tuning)")
    ap.add_argument("--fp32", action="store_true",
                    help="no bfloat16 autocast (it is about 1.5x faster on CPUs with AMX or "
                         "AVX512-BF16, and the weights and the loss stay float32)")
    a = ap.parse_args()
    torch.manual_seed(a.seed)
    torch.set_num_threads(a.threads)
    w, h = (int(v) for v in a.size.split("x"))
    items = [s for d in a.data for s in samples(d / "train")]
    print(f"{len(items)} training images at {w}x{h}", flush=True)
    total = a.steps or a.epochs * max(1, len(items) // a.batch)
    return Run(a, np.random.default_rng(a.seed), w, h, items, total)


def initialise(model: torch.nn.Module, run: Run) -> None:
    """Load ``--init`` weights when given."""
    if run.args.init is not None:
        model.load_state_dict(torch.load(run.args.init, map_location="cpu")["state_dict"])
        print(f"starting from {run.args.init}", flush=True)


def optimiser(model: torch.nn.Module, run: Run, weight_decay: float,
              ) -> tuple[torch.optim.Optimizer, torch.optim.lr_scheduler.LRScheduler]:
    opt = torch.optim.AdamW(model.parameters(), lr=run.args.lr, weight_decay=weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=run.args.lr, total_steps=run.total,
                                                pct_start=0.1)
    return opt, sched


def batches(run: Run, repeats: np.ndarray | None = None) -> Iterator[tuple[int, np.ndarray]]:
    """(step, indices) for ``run.total`` steps of shuffled epochs (last partial batch
    dropped). ``repeats``: per item, how many times an epoch holds it on average (repeat
    factor sampling, LVIS); the fraction is rounded stochastically each epoch."""
    step, n, b = 0, len(run.items), run.args.batch
    while True:
        if repeats is None:
            order = run.rng.permutation(n)
        else:
            k = np.floor(repeats) + (run.rng.random(n) < repeats - np.floor(repeats))
            order = run.rng.permutation(np.repeat(np.arange(n), k.astype(np.int64)))
        for start_ in range(0, len(order) - b + 1, b):
            step += 1
            yield step, order[start_:start_ + b]
            if step >= run.total:
                return


def autocast(run: Run) -> contextlib.AbstractContextManager[object]:
    """bfloat16 autocast for the forward pass unless ``--fp32``."""
    if run.args.fp32:
        return contextlib.nullcontext()
    return torch.autocast("cpu", dtype=torch.bfloat16)


def repeat_factors(classes: list[np.ndarray], threshold: float) -> np.ndarray:
    """Repeat factor sampling (Gupta et al., LVIS 2019): a class in a fraction ``f`` of the
    images gets ``max(1, sqrt(threshold / f))``, an image the largest factor of its classes
    (1 for an image without boxes). ``threshold`` 0 turns it off (all ones)."""
    n = len(classes)
    out = np.ones(n)
    if threshold <= 0 or n == 0:
        return out
    present = [np.unique(c.astype(np.int64)) for c in classes]
    counts = np.bincount(np.concatenate([*present, np.zeros(0, np.int64)]))
    with np.errstate(divide="ignore"):
        per_class = np.maximum(1.0, np.sqrt(threshold / (counts / n)))
    for i, c in enumerate(present):
        if len(c):
            out[i] = float(per_class[c].max())
    return out


class Ema:
    """Exponential moving average of the weights (YOLOv5's ModelEMA): decay ramps up as
    ``decay * (1 - exp(-updates / ramp))``; buffers (batch-norm statistics) are averaged
    too. The average is what gets saved and exported."""

    def __init__(self, model: torch.nn.Module, decay: float = 0.9995, ramp: float = 1000.0):
        self.model = copy.deepcopy(model).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.decay, self.ramp, self.updates = decay, ramp, 0

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        self.updates += 1
        d = self.decay * (1 - math.exp(-self.updates / self.ramp))
        src = model.state_dict()
        for k, v in self.model.state_dict().items():
            if v.dtype.is_floating_point:
                v.mul_(d).add_(src[k].detach(), alpha=1 - d)
            else:
                v.copy_(src[k])


def as_input(images: np.ndarray) -> torch.Tensor:
    """(B, H, W, 3) RGB uint8 -> (B, 3, H, W) float 0-1, in channels-last memory."""
    return torch.from_numpy(images).permute(0, 3, 1, 2).float().div_(255.0)


def take_step(model: torch.nn.Module, loss: torch.Tensor, opt: torch.optim.Optimizer,
              sched: torch.optim.lr_scheduler.LRScheduler, ema: Ema,
              clip: float | None = None) -> None:
    """Backward, optional gradient-norm clip, optimiser and schedule step, EMA update."""
    opt.zero_grad()
    loss.backward()
    if clip is not None:
        torch.nn.utils.clip_grad_norm_(model.parameters(), clip)
    opt.step()
    sched.step()
    ema.update(model)
