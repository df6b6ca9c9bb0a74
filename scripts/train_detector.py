"""Train the reference detector (YOLOv5-style, 12 classes) on the simulator's training export.

Usage: python scripts/train_detector.py --data DIR [DIR ...] --out CKPT [--epochs E]
       [--steps N] [--batch B] [--size 640x384] [--warm-size 512x288] [--warm-fraction F]
       [--seed S] [--threads T] [--fp32] [--box-loss ciou|giou] [--level-margin M]
       [--level-by area|long] [--repeat-threshold T]
       [--init-onnx ONNX] [--negatives DIR] [--negative-views K] [--negative-share F]
       [--positive-views K] [--positive-share F]
       [--degrade P] [--hsv P] [--distort P] [--save-every N] [--distill W]
DIR is a directory written by ``hdmap sim`` (its ``train/``). Progressive resizing: the first
``--warm-fraction`` of the steps run at ``--warm-size`` (cheaper), the rest at ``--size``,
the input the model is exported with (640x384 holds a 640x360 frame at scale 1). Images
holding rare classes are repeated (repeat factor sampling); ``--epochs`` still counts the
number of images, so repeats change what a step sees, not how many steps run. The saved
weights are the exponential moving average. CPU, seeded: the same data, seed and thread
count give the same weights. ``--steps`` stops early (the tests' smoke run).

Hard-negative fine-tuning (issue 19): ``--init-onnx`` starts from an exported detector (its
weights rebuilt by ``training.from_onnx``; the batch norms, folded into the convolutions by
the export, stay frozen in eval mode); ``--negatives`` adds the ``train`` split of a real-image
set (``tests/data/real_images``: photos without our classes, no boxes, so every cell learns
"nothing here"), each as ``--negative-views`` random crops, drawn as ``--negative-share`` of
the images; ``--degrade`` blurs and JPEG-compresses that share of every image
(training.augment); ``--hsv P`` jitters hue, saturation and value of that share;
``--distort P`` bends that share through a lens with radial distortion, boxes with it;
``--save-every`` writes the checkpoint every N steps. The same set's ``train`` photos boxed by
hand (``labelled`` yes, some class present) are real positives: ``--positive-views`` crops
each with their boxes (training.augment.positive_views), drawn as ``--positive-share`` of the
images (0: not used). Each share is reckoned against the simulator images alone, so with
both the real photos come out a little under their shares (0.35 and 0.15: about 31 % and
10 % of the draws).
``--distill W`` keeps what the starting model knows (learning without forgetting): on the
simulator images of each batch (but those of ``--no-distill`` directories) the starting
model, frozen, is the teacher, and ``W`` times
:func:`training.detloss.distillation` (its objectness and classes as soft targets, its
boxes where it sees an object) is added to the loss, so the negatives move the objectness
of real photos and little else.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hdmap.mapping.types import CLASSES
from training.augment import (
    degrade,
    hsv_jitter,
    lens_distortion,
    negative_views,
    positive_views,
)
from training.common import (
    Ema,
    Run,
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
from training.detloss import distillation, loss
from training.from_onnx import rebuild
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
    ap.add_argument("--init-onnx", type=Path,
                    help="start from this exported detector (batch norms frozen)")
    ap.add_argument("--negatives", type=Path,
                    help="a real-image set (index.csv): its train split's negatives")
    ap.add_argument("--negative-views", type=int, default=8,
                    help="random crops of each negative")
    ap.add_argument("--negative-share", type=float, default=0.25,
                    help="share of the drawn images that are negatives")
    ap.add_argument("--positive-views", type=int, default=8,
                    help="random crops of each real photo boxed by hand (train split)")
    ap.add_argument("--positive-share", type=float, default=0.0,
                    help="share of the drawn images that are real positives (0: none)")
    ap.add_argument("--degrade", type=float, default=0.0,
                    help="probability of motion blur, and of JPEG artefacts, per image")
    ap.add_argument("--distort", type=float, default=0.0,
                    help="probability of radial lens distortion (k1 -0.2 .. 0.1) per image, "
                         "boxes bent with it")
    ap.add_argument("--save-every", type=int, default=0, help="checkpoint every N steps")
    ap.add_argument("--hsv", type=float, default=0.0,
                    help="probability of hue / saturation / value jitter per image")
    ap.add_argument("--no-distill", type=Path, nargs="+", default=[],
                    help="--data directories trained on their labels alone, without the "
                         "teacher (frames unlike those the starting model learnt, such as "
                         "hdmap sim --style varied: its guesses there are not worth keeping)")
    ap.add_argument("--distill", type=float, default=0.0,
                    help="weight of the distillation loss on simulator images: the outputs "
                         "are pulled towards the starting model's (needs --init-onnx; 0: off)")


def _negatives(root: Path) -> list[Path]:
    """The ``train`` split's pure negatives (no class present) of a real-image set."""
    with (root / "index.csv").open() as f:
        rows = list(csv.DictReader(f))
    return [root / r["file"] for r in rows if r["split"] == "train" and not r["present"]]


def _positives(root: Path) -> list[tuple[Path, Path]]:
    """The ``train`` split's photos boxed by hand that hold some class: (image, YOLO labels)."""
    with (root / "index.csv").open() as f:
        rows = list(csv.DictReader(f))
    return [(root / r["file"], root / "labels" / f"{Path(r['file']).stem}.txt") for r in rows
            if r["split"] == "train" and r["present"] and r["labelled"] == "yes"]


def _add(run: Run, arrays: dict[tuple[int, int], np.ndarray],
         labels: dict[tuple[int, int], list[np.ndarray]], repeats: np.ndarray,
         views: dict[tuple[int, int], list[tuple[np.ndarray, np.ndarray]]], share: float,
         n_base: float) -> np.ndarray:
    """Appends ``views`` (per input size, the same number) drawn as ``share`` of an epoch's
    draws against ``n_base`` draws of the simulator images; returns the new repeat factors."""
    n = len(next(iter(views.values())))
    for wh, vs in views.items():
        arrays[wh] = np.concatenate([arrays[wh], np.stack([v for v, _ in vs])])
        labels[wh] += [lab for _, lab in vs]
    k = share / (1 - share) * n_base / max(n, 1)
    run.items.extend(run.items[:1] * n)  # placeholders: batches() counts items
    return np.concatenate([repeats, np.full(n, k)])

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
    n_sim_items = len(repeats)  # the simulator images come first; negatives after them
    own = {d.resolve() for d in run.args.no_distill}
    if own - {d.resolve() for d in run.args.data}:
        raise SystemExit("--no-distill: every directory must also be one of --data")
    taught = np.array([(s.image.resolve().parents[2] not in own) for s in run.items])
    n_base = float(repeats.sum())
    if run.args.positive_share > 0 and run.args.negatives is None:
        raise SystemExit("--positive-share needs --negatives DIR (the real-image set that "
                         "holds the boxed photos)")
    if run.args.negatives is not None:
        negs = _negatives(run.args.negatives)
        if not negs:
            raise SystemExit(f"--negatives {run.args.negatives}: no train photo without our "
                             "classes in its index.csv")
        n_sim = len(repeats)
        views = {wh: [(v, np.zeros((0, 5), np.float32)) for p in negs for v in negative_views(
            cv2.imread(str(p)), run.args.negative_views, *wh, run.rng)] for wh in sizes}
        repeats = _add(run, arrays, labels, repeats, views, run.args.negative_share, n_base)
        print(f"{len(negs)} real negatives x {run.args.negative_views} views, "
              f"{run.args.negative_share:.0%} of the draws (factor {repeats[-1]:.2f}); "
              f"{n_sim} simulator images", flush=True)
        if run.args.positive_share > 0:
            pos = _positives(run.args.negatives)
            if not pos:
                raise SystemExit(f"--positive-share: no train photo of {run.args.negatives} "
                                 "is boxed by hand (labelled yes, some class present)")
            pviews = {wh: [v for img, lab in pos for v in positive_views(
                cv2.imread(str(img)), np.loadtxt(lab, ndmin=2).astype(np.float32),
                run.args.positive_views, *wh, run.rng)] for wh in sizes}
            if len({len(v) for v in pviews.values()}) != 1:
                raise SystemExit("real positives: a different number of views per size")
            repeats = _add(run, arrays, labels, repeats, pviews, run.args.positive_share, n_base)
            n_boxes = sum(len(lab) for _, lab in pviews[sizes[-1]])
            print(f"{len(pos)} real positives as {len(pviews[sizes[-1]])} views "
                  f"({n_boxes} boxes), {run.args.positive_share:.0%} of the draws", flush=True)
    print(f"repeat factors: mean {repeats.mean():.2f}, max {repeats.max():.2f}", flush=True)
    if run.args.init_onnx is not None:
        model = rebuild(run.args.init_onnx, len(CLASSES), (run.width, run.height))
        print(f"starting from {run.args.init_onnx} (rebuilt)", flush=True)
    else:
        model = YoloS(len(CLASSES))
    model = model.to(memory_format=torch.channels_last)
    teacher = None
    if run.args.distill > 0:
        if run.args.init_onnx is None:
            raise SystemExit("--distill needs --init-onnx (the teacher is the starting model)")
        teacher = rebuild(run.args.init_onnx, len(CLASSES), (run.width, run.height)).eval()
        teacher = teacher.to(memory_format=torch.channels_last)
        for p_ in teacher.parameters():
            p_.requires_grad_(False)
    initialise(model, run)
    ema = Ema(model)
    opt, sched = optimiser(model, run, weight_decay=5e-4)
    model.train()
    if run.args.init_onnx is not None:  # folded batch norms: keep them the identity
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.eval()
    t0 = time.time()
    for step, idx in batches(run, repeats):
        wh = sizes[0] if step <= warm_steps else sizes[-1]
        raw = arrays[wh][idx]
        if run.args.degrade > 0:
            raw = np.stack([degrade(im, run.rng, run.args.degrade) for im in raw])
        if run.args.hsv > 0:
            raw = np.stack([hsv_jitter(im, run.rng) if run.rng.random() < run.args.hsv else im
                            for im in raw])
        labs = [labels[wh][i] for i in idx]
        if run.args.distort > 0:
            raw = raw.copy()
            for k in np.flatnonzero(run.rng.random(len(idx)) < run.args.distort):
                raw[k], labs[k] = lens_distortion(raw[k], labs[k],
                                                  float(run.rng.uniform(-0.2, 0.1)))
        x = as_input(raw)
        tg = [torch.from_numpy(lab.copy()) for lab in labs]
        for k in np.flatnonzero(run.rng.random(len(idx)) < 0.5):  # horizontal flips
            x[k] = x[k].flip(-1)
            if len(tg[k]):
                tg[k][:, 1] = wh[0] - tg[k][:, 1]
        x = x * float(run.rng.uniform(0.7, 1.3))  # brightness
        x = x.clamp(0, 1)
        with autocast(run):
            outs = model(x)
        lt, parts = loss([o.float() for o in outs], tg, len(CLASSES),  # type: ignore[union-attr]
                         box=run.args.box_loss, level_margin=run.args.level_margin,
                         level_by=run.args.level_by)
        sim = torch.from_numpy(taught[np.minimum(idx, n_sim_items - 1)] & (idx < n_sim_items))
        if teacher is not None and bool(sim.any()):
            with torch.no_grad(), autocast(run):
                t_outs = teacher(x[sim])
            ld = distillation([o.float()[sim] for o in outs],
                              [o.float() for o in t_outs])
            lt = lt + run.args.distill * ld * len(idx)
            parts["distill"] = float(ld.detach())
        take_step(model, lt, opt, sched, ema, clip=10.0)
        if step == 1 or step % 20 == 0 or step == run.total:
            print(f"step {step}/{run.total} {wh[0]}x{wh[1]} loss {float(lt.detach()):.3f} "
                  f"box {parts['box']:.3f} obj {parts['obj']:.4f} cls {parts['cls']:.4f} "
                  f"distill {parts.get('distill', 0.0):.4f} {time.time() - t0:.0f}s", flush=True)
        if run.args.save_every and step % run.args.save_every == 0 and step < run.total:
            _save(run, ema, step)
            print(f"checkpoint {run.args.out} at step {step}", flush=True)
    _save(run, ema, run.total)
    print(f"saved {run.args.out} (EMA weights) after {time.time() - t0:.0f}s")


def _save(run: Run, ema: Ema, steps: int) -> None:
    run.args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = run.args.out.with_suffix(".tmp")
    torch.save({"state_dict": ema.model.state_dict(), "size": (run.width, run.height),
                "classes": list(CLASSES), "seed": run.args.seed, "steps": steps,
                **({"init_onnx": str(run.args.init_onnx)} if run.args.init_onnx else {})},
               tmp)
    tmp.replace(run.args.out)


if __name__ == "__main__":
    main()
