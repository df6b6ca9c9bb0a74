"""The evidence's storage budget: a session's evidence images at most a share of its bundle
(issue 28: "evidence storage <= 5 % of a session's bundle size at the defaults").

The budget is ``EvidenceOptions.max_share`` (``HDMAP_EVIDENCE_MAX_SHARE``, 0.05) of the
bundle's bytes (the zip, or a directory's files). Perception's images and their index
(:func:`index_bytes`, estimated before thinning) get ``PERCEPTION_SHARE`` of it; the rest
is kept for the missed views the mapping stage draws later
(``hdmap.service.evidence.store_misses``), which are never dropped for the budget: a missed
view is the evidence of a delete (a few kB each, at most ``max_misses``).
When perception's images are over their part, :func:`fit_budget` takes, in this order and
only as far as needed:

1. the views no observation shows (kept for drawing misses on): every second one dropped,
   again and again, the first always kept (misses are then drawn on the nearest view left);
2. every image re-encoded at a lower JPEG quality (``QUALITY_STEPS``; never below the last);
3. every image shrunk (``SCALE_STEPS`` of its sides, at the last quality; a view's ``scale``
   and the observations' boxes in it follow), never below ``MIN_LONG_PX`` on its long side;
4. nothing more: what is still over stays (the crops and the observations' keyframes are
   the evidence itself), and the set says so (``budget["over"]``).

Each step is recorded in ``EvidenceSet.budget`` (bytes before and after, views dropped, the
quality used), which the service keeps in the session's evidence index.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from hdmap.pipeline.evidence import EvidenceSet, encode_jpeg

PERCEPTION_SHARE = 0.85  # of the budget: perception's images; the rest: the misses drawn later
QUALITY_STEPS = (45, 30)  # the JPEG qualities tried in turn when dropping views is not enough
SCALE_STEPS = (0.75, 0.5)  # then the images' sides shrunk by these factors of the original
MIN_LONG_PX = 96  # an image is never shrunk below this long side


def bundle_bytes(path: str | Path) -> int:
    """The bytes of the bundle at ``path``: a file's size, or the sum of a directory's files;
    0 when there is nothing there."""
    p = Path(path)
    if p.is_file():
        return p.stat().st_size
    if p.is_dir():
        return sum(f.stat().st_size for f in p.rglob("*") if f.is_file())
    return 0


def index_bytes(ev: EvidenceSet) -> int:
    """About the bytes of the session's evidence index (``hdmap.service.evidence.index_doc``):
    its observations, views and sizes as JSON, each image name there carrying a generation
    (``.`` and up to 16 hex digits), and a header; the budget counts it with the images."""
    doc = json.dumps([ev.observations, ev.views, {k: list(v) for k, v in ev.sizes.items()}])
    names = 2 * len(ev.observations) + 2 * len(ev.views) + len(ev.sizes)
    return len(doc) + 17 * names + 512


def total_bytes(ev: EvidenceSet) -> int:
    return sum(len(b) for b in ev.images.values())


def fit_budget(ev: EvidenceSet, session_budget_bytes: int) -> None:
    """Bring ``ev``'s images within their part of ``session_budget_bytes`` (the whole
    session's, misses included) as far as the steps above allow (in place); <= 0: no
    budget."""
    before = total_bytes(ev)
    limited = session_budget_bytes > 0
    budget_bytes = max(0, int(PERCEPTION_SHARE * session_budget_bytes) - index_bytes(ev))
    ev.budget = {"session_budget_bytes": int(session_budget_bytes),
                 "budget_bytes": budget_bytes, "bytes_before": before, "views_dropped": 0,
                 "quality": None}
    if limited and before > budget_bytes:
        ev.budget["views_dropped"] = _thin_views(ev, budget_bytes)
        for q in QUALITY_STEPS:
            if total_bytes(ev) <= budget_bytes:
                break
            _reencode(ev, q)
            ev.budget["quality"] = q
        originals = (dict(ev.images), [float(v["scale"]) for v in ev.views],
                     [o.get("box") for o in ev.observations])
        for f in SCALE_STEPS:
            if total_bytes(ev) <= budget_bytes:
                break
            _shrink(ev, originals, f, QUALITY_STEPS[-1])
            ev.budget["shrunk"] = f
    ev.budget["bytes"] = total_bytes(ev)
    ev.budget["over"] = limited and ev.budget["bytes"] > budget_bytes


def _thin_views(ev: EvidenceSet, budget_bytes: int) -> int:
    """Drop every second view that no observation shows until within budget or one is left;
    the number dropped."""
    shown = {str(o["keyframe"]) for o in ev.observations}
    dropped = 0
    while total_bytes(ev) > budget_bytes:
        spare = [v for v in ev.views if str(v["name"]) not in shown]
        gone = {str(v["name"]) for v in spare[1::2]}
        if not gone:
            break
        ev.views = [v for v in ev.views if str(v["name"]) not in gone]
        for name in gone:
            ev.images.pop(name, None)
            ev.sizes.pop(name, None)
        dropped += len(gone)
    return dropped


def _reencode(ev: EvidenceSet, quality: int) -> None:
    for name, data in list(ev.images.items()):
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if img is None:  # our own encoding: cannot happen; keep the bytes as they are
            continue
        smaller = encode_jpeg(np.asarray(img, np.uint8), quality)
        if len(smaller) < len(data):
            ev.images[name] = smaller


def _shrink(ev: EvidenceSet, originals: tuple[dict[str, bytes], list[float], list[Any]],
            factor: float, quality: int) -> None:
    """Each image as it was before any shrinking (``originals``: the images, the views'
    scales, the observations' boxes) with its sides times ``factor`` (its long side at least
    ``MIN_LONG_PX``); the views' ``scale`` and the observations' boxes on them follow."""
    images, scales, boxes = originals
    applied: dict[str, float] = {}
    for name, data in images.items():
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            continue
        h, w = img.shape[:2]
        f = min(1.0, max(factor, MIN_LONG_PX / max(h, w)))
        size = (max(1, round(w * f)), max(1, round(h * f)))
        small = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
        ev.images[name] = encode_jpeg(np.asarray(small, np.uint8), quality)
        ev.sizes[name] = (size[0], size[1])
        applied[name] = size[0] / w
    for v, scale in zip(ev.views, scales, strict=True):
        v["scale"] = scale * applied.get(str(v["name"]), 1.0)
    for o, box in zip(ev.observations, boxes, strict=True):
        if box is not None:
            f = applied.get(str(o["keyframe"]), 1.0)
            o["box"] = [int(box[0] * f), int(box[1] * f), int(np.ceil(box[2] * f)),
                        int(np.ceil(box[3] * f))]
