"""YOLOv5-style training targets and loss for the anchor-free head of :class:`YoloS`:
the GT's level is chosen by its longer side (near a level boundary, both levels: more
positives, the largest gain measured in short runs), the cell holding
its centre and the two nearest neighbours are positives; CIoU box loss (YOLOv5's; GIoU
selectable), objectness BCE towards the IoU, class BCE."""

from __future__ import annotations

import math

import torch
from torch import Tensor
from torch.nn import functional as F  # noqa: N812

LEVEL_MAX = (48.0, 128.0, 1e9)  # a GT whose size is below this goes to that level
BALANCE = (4.0, 1.0, 0.4)


def _iou_hull(a: Tensor, b: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """IoU, union area and the hull's (w, h) of (n, 4) cx, cy, w, h boxes, pairwise."""
    a1, a2 = a[:, :2] - a[:, 2:] / 2, a[:, :2] + a[:, 2:] / 2
    b1, b2 = b[:, :2] - b[:, 2:] / 2, b[:, :2] + b[:, 2:] / 2
    inter = (torch.min(a2, b2) - torch.max(a1, b1)).clamp(0).prod(1)
    union = a[:, 2:].prod(1) + b[:, 2:].prod(1) - inter + 1e-9
    return inter / union, union, torch.max(a2, b2) - torch.min(a1, b1)


def giou(a: Tensor, b: Tensor) -> Tensor:
    """GIoU of (n, 4) cx, cy, w, h boxes, pairwise along n."""
    iou, union, hull_wh = _iou_hull(a, b)
    hull = hull_wh.clamp(0).prod(1) + 1e-9
    return iou - (hull - union) / hull


def ciou(a: Tensor, b: Tensor) -> Tensor:
    """Complete IoU (Zheng et al. 2020) of (n, 4) cx, cy, w, h boxes, pairwise along n: IoU
    less the centre distance over the hull diagonal, squared, less the aspect-ratio term."""
    iou, _, hull_wh = _iou_hull(a, b)
    diag2 = (hull_wh**2).sum(1) + 1e-9
    rho2 = ((a[:, :2] - b[:, :2]) ** 2).sum(1)
    v = (4 / math.pi**2) * (torch.atan(b[:, 2] / (b[:, 3] + 1e-9))
                            - torch.atan(a[:, 2] / (a[:, 3] + 1e-9))) ** 2
    with torch.no_grad():
        alpha = v / (v + 1 - iou).clamp_min(1e-7)
    return iou - rho2 / diag2 - alpha * v


def loss(outs: list[Tensor], targets: list[Tensor], nc: int,
         strides: tuple[int, ...] = (8, 16, 32), box: str = "ciou",
         level_margin: float = 1.5, level_by: str = "long") -> tuple[Tensor, dict[str, float]]:
    """``targets``: per image (n, 5) [class, cx, cy, w, h] in input pixels. ``box``: "ciou"
    or "giou". ``level_margin`` > 1 also trains a GT at the neighbouring level when its
    size is within that factor of the boundary (more positives; 1: one level). ``level_by``:
    the size is the longer side ("long") or sqrt(w h) ("area", which sends thin poles to
    stride 8 and scored worse in short runs: docs/benchmarks.md)."""
    overlap = ciou if box == "ciou" else giou
    dev = outs[0].device
    lbox, lobj, lcls = (torch.zeros((), device=dev) for _ in range(3))
    bsz = outs[0].shape[0]
    for lvl, (o, s) in enumerate(zip(outs, strides, strict=True)):
        b, _, h, w = o.shape
        p = o.permute(0, 2, 3, 1)  # (B, H, W, 5 + nc)
        tobj = torch.zeros((b, h, w), device=dev)
        bi, gi, gj, tb, tc = [], [], [], [], []
        lo = LEVEL_MAX[lvl - 1] / level_margin if lvl else 0.0
        hi = LEVEL_MAX[lvl] * level_margin
        for k, t in enumerate(targets):
            if not len(t):
                continue
            size = (t[:, 3] * t[:, 4]).sqrt() if level_by == "area" else t[:, 3:5].max(1).values
            t = t[(size >= lo) & (size < hi)]
            if not len(t):
                continue
            g = t[:, 1:3] / s
            cells = [g.floor()]
            frac = g - g.floor()
            cells.append(g.floor() + torch.stack([torch.where(frac[:, 0] < 0.5, -1.0, 1.0),
                                                  torch.zeros(len(g), device=dev)], 1))
            cells.append(g.floor() + torch.stack([torch.zeros(len(g), device=dev),
                                                  torch.where(frac[:, 1] < 0.5, -1.0, 1.0)], 1))
            for c in cells:
                ok = (c[:, 0] >= 0) & (c[:, 0] < w) & (c[:, 1] >= 0) & (c[:, 1] < h)
                bi.append(torch.full((int(ok.sum()),), k, device=dev, dtype=torch.long))
                gi.append(c[ok, 0].long())
                gj.append(c[ok, 1].long())
                tb.append(t[ok, 1:5])
                tc.append(t[ok, 0].long())
        if bi:
            bb, ii, jj = torch.cat(bi), torch.cat(gi), torch.cat(gj)
            tbox, tcls = torch.cat(tb), torch.cat(tc)
            ps = p[bb, jj, ii]
            xy = (ps[:, :2].sigmoid() * 2 - 0.5 + torch.stack([ii, jj], 1)) * s
            wh = torch.exp(ps[:, 2:4].clamp(-6, 6)) * s
            g_ = overlap(torch.cat([xy, wh], 1), tbox)
            lbox = lbox + (1 - g_).mean()
            tobj[bb, jj, ii] = g_.detach().clamp(0).to(tobj.dtype)
            onehot = F.one_hot(tcls, nc).float()
            lcls = lcls + F.binary_cross_entropy_with_logits(ps[:, 5:], onehot)
        lobj = lobj + BALANCE[lvl] * F.binary_cross_entropy_with_logits(p[..., 4], tobj)
    total = (0.05 * lbox + 1.0 * lobj + 0.5 * lcls) * bsz
    return total, {"box": float(lbox.detach()), "obj": float(lobj.detach()),
                   "cls": float(lcls.detach())}


def _soft_bce(logits: Tensor, target: Tensor) -> Tensor:
    """BCE against soft targets less the targets' own entropy: 0 where the two agree."""
    return (F.binary_cross_entropy_with_logits(logits, target, reduction="none")
            - F.binary_cross_entropy(target, target, reduction="none"))


def distillation(student: list[Tensor], teacher: list[Tensor]) -> Tensor:
    """Learning without forgetting for the detector: per level, the teacher's objectness as
    a soft target at every cell (weighted like :func:`loss`), its classes and boxes where it
    sees an object (weighted by its objectness). Raw head maps (B, 5 + nc, H, W) in."""
    total = torch.zeros((), device=student[0].device)
    for lvl, (s, t) in enumerate(zip(student, teacher, strict=True)):
        p_obj = t[:, 4].sigmoid()
        w = p_obj.unsqueeze(1)
        norm = p_obj.sum().clamp_min(1.0)
        total = total + BALANCE[lvl] * _soft_bce(s[:, 4], p_obj).mean()
        total = total + 0.5 * (w * _soft_bce(s[:, 5:], t[:, 5:].sigmoid())).sum() / norm
        total = total + 0.05 * (w * (s[:, :4] - t[:, :4]) ** 2).sum() / norm
    return total
