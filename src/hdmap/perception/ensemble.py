"""Several detectors as one: the COCO-trained real-image model and our own model run on the
same frames, and the result is one set of boxes per frame in our classes.

Each detector serves the classes its manifest's ``serves`` lists (default: every class its
``class_map`` reaches). A box of a class its model does not serve, or of a model class that
is none of ours, is dropped. The boxes of all the detectors are then merged by class-wise
non-maximum suppression on *our* class (a COCO ``car`` and ``truck`` on one vehicle are one
``dynamic_obstacle``; our model's and the COCO model's traffic light on one head are one),
best score kept. ``Boxes.cls`` of the result indexes :data:`hdmap.mapping.types.CLASSES`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from hdmap.mapping.types import CLASSES
from hdmap.perception.detector import Boxes, Detector, nms

CLASS_INDEX = {c: i for i, c in enumerate(CLASSES)}


def served(det: Detector) -> frozenset[str]:
    """The classes ``det`` serves: its manifest's ``serves``, else all it maps to."""
    listed = det.m.extra.get("serves")
    if listed is not None:
        return frozenset(str(c) for c in listed) & frozenset(CLASSES)
    return frozenset(str(n) for n in det.ours if n)


def in_our_classes(b: Boxes, serves: frozenset[str]) -> Boxes:
    """The boxes of the classes in ``serves``, ``cls`` re-indexed to our CLASSES."""
    keep = np.isin(b.name, list(serves)) if len(b.name) else np.zeros(0, bool)
    names = b.name[keep]
    cls = np.array([CLASS_INDEX[str(n)] for n in names], np.int64)
    return Boxes(b.xyxy[keep], b.score[keep], cls, names)


def merge(parts: Sequence[Boxes], iou: float) -> Boxes:
    """Boxes in our classes from several models -> one set (class-wise NMS, best first)."""
    xyxy = np.concatenate([p.xyxy for p in parts]).astype(np.float32).reshape(-1, 4)
    score = np.concatenate([p.score for p in parts]).astype(np.float32)
    cls = np.concatenate([p.cls for p in parts]).astype(np.int64)
    name: NDArray[np.str_] = np.concatenate([p.name for p in parts]).astype(str)
    if not len(score):
        return Boxes(xyxy, score, cls, name)
    keep = nms(xyxy, score, cls, iou)
    return Boxes(xyxy[keep], score[keep], cls[keep], name[keep])


class DetectorSet:
    """Detectors run on the same images; called like one :class:`Detector`. ``every[k]``:
    detector ``k`` runs only on the images whose position in the session's keyframes is a
    multiple of it (``positions`` of :meth:`__call__`; 1: every image)."""

    def __init__(self, detectors: Sequence[Detector], iou: float = 0.5,
                 every: Sequence[int] | None = None) -> None:
        if not detectors:
            raise ValueError("a DetectorSet needs at least one detector")
        self.detectors = list(detectors)
        self.serves = [served(d) for d in self.detectors]
        self.iou = iou
        self.every = list(every) if every is not None else [1] * len(self.detectors)
        if len(self.every) != len(self.detectors) or min(self.every) < 1:
            raise ValueError(f"every {self.every} must give each detector a stride >= 1")

    @property
    def conf(self) -> float:
        return min(d.conf for d in self.detectors)

    def serving(self) -> dict[str, list[str]]:
        """Our class -> the names of the models that serve it."""
        out: dict[str, list[str]] = {}
        for d, s in zip(self.detectors, self.serves, strict=True):
            for c in sorted(s, key=CLASS_INDEX.__getitem__):
                out.setdefault(c, []).append(d.m.name)
        return dict(sorted(out.items(), key=lambda kv: CLASS_INDEX[kv[0]]))

    def runs_all(self, position: int) -> bool:
        """Whether every detector runs on the keyframe at ``position`` (its strides)."""
        return all(position % n == 0 for n in self.every)

    def __call__(self, images: list[NDArray[np.uint8]],
                 positions: Sequence[int] | None = None) -> list[Boxes]:
        """Boxes per image in our classes; ``positions``: each image's index among the
        session's keyframes (for ``every``; None: every detector on every image)."""
        pos = list(positions) if positions is not None else [0] * len(images)
        per_model = [self._run(d, n, images, pos)
                     for d, n in zip(self.detectors, self.every, strict=True)]
        return [merge([in_our_classes(found[k], s)
                       for found, s in zip(per_model, self.serves, strict=True)], self.iou)
                for k in range(len(images))]

    @staticmethod
    def _run(det: Detector, every: int, images: list[NDArray[np.uint8]],
             pos: list[int]) -> list[Boxes]:
        """``det`` on the images at its stride; the others get no boxes of it."""
        chosen = [k for k, p in enumerate(pos) if p % every == 0]
        found = dict(zip(chosen, det([images[k] for k in chosen]), strict=True)) \
            if chosen else {}
        none = Boxes(np.zeros((0, 4), np.float32), np.zeros(0, np.float32),
                     np.zeros(0, np.int64), np.zeros(0, str))
        return [found.get(k, none) for k in range(len(images))]
