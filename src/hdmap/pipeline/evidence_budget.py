"""The evidence's storage budget: a session's evidence images at most a share of its bundle
(issue 28: "evidence storage <= 5 % of a session's bundle size at the defaults").

The budget is ``EvidenceOptions.max_share`` (``HDMAP_EVIDENCE_MAX_SHARE``, 0.05) of the
bundle's bytes (the zip, or a directory's files). Perception's images get
``PERCEPTION_SHARE`` of it; the rest is kept for the missed views the mapping stage draws
later (``hdmap.service.evidence.store_misses``), which are never dropped for the budget: a
missed view is the evidence of a delete (a few kB each, at most ``max_misses``).
When perception's images are over their part, :func:`fit_budget` takes, in this order and
only as far as needed:

1. the views no observation shows (kept for drawing misses on): every second one dropped,
   again and again, the first always kept (misses are then drawn on the nearest view left);
2. every image re-encoded at a lower JPEG quality (``QUALITY_STEPS``; never below the last);
3. nothing more: what is still over stays (the crops and the observations' keyframes are
   the evidence itself), and the set says so (``budget["over"]``).

Each step is recorded in ``EvidenceSet.budget`` (bytes before and after, views dropped, the
quality used), which the service keeps in the session's evidence index.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from hdmap.pipeline.evidence import EvidenceSet, encode_jpeg

PERCEPTION_SHARE = 0.85  # of the budget: perception's images; the rest: the misses drawn later
QUALITY_STEPS = (45, 30)  # the JPEG qualities tried in turn when dropping views is not enough


def bundle_bytes(path: str | Path) -> int:
    """The bytes of the bundle at ``path``: a file's size, or the sum of a directory's files;
    0 when there is nothing there."""
    p = Path(path)
    if p.is_file():
        return p.stat().st_size
    if p.is_dir():
        return sum(f.stat().st_size for f in p.rglob("*") if f.is_file())
    return 0


def total_bytes(ev: EvidenceSet) -> int:
    return sum(len(b) for b in ev.images.values())


def fit_budget(ev: EvidenceSet, session_budget_bytes: int) -> None:
    """Bring ``ev``'s images within their part of ``session_budget_bytes`` (the whole
    session's, misses included) as far as the steps above allow (in place); <= 0: no
    budget."""
    before = total_bytes(ev)
    budget_bytes = int(PERCEPTION_SHARE * session_budget_bytes)
    ev.budget = {"session_budget_bytes": int(session_budget_bytes),
                 "budget_bytes": budget_bytes, "bytes_before": before, "views_dropped": 0,
                 "quality": None}
    if budget_bytes > 0 and before > budget_bytes:
        ev.budget["views_dropped"] = _thin_views(ev, budget_bytes)
        for q in QUALITY_STEPS:
            if total_bytes(ev) <= budget_bytes:
                break
            _reencode(ev, q)
            ev.budget["quality"] = q
    ev.budget["bytes"] = total_bytes(ev)
    ev.budget["over"] = budget_bytes > 0 and ev.budget["bytes"] > budget_bytes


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
