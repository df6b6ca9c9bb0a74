"""What both training scripts share: arguments, seeding, data listing, optimiser, batches."""

from __future__ import annotations

import argparse
from collections.abc import Iterator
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


def start(doc: str | None, epochs: int, batch: int, size: str, lr: float) -> Run:
    """Parse the common arguments, seed torch and numpy, list the training images."""
    ap = argparse.ArgumentParser(description=doc)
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


def batches(run: Run) -> Iterator[tuple[int, np.ndarray]]:
    """(step, indices) for ``run.total`` steps of shuffled epochs (last partial batch
    dropped)."""
    step, n, b = 0, len(run.items), run.args.batch
    while True:
        order = run.rng.permutation(n)
        for start_ in range(0, n - b + 1, b):
            step += 1
            yield step, order[start_:start_ + b]
            if step >= run.total:
                return
