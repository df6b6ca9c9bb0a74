"""Repeat factor sampling in the training scripts (scripts/training/common.py)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch", reason="the train extra is installed by scripts/test.sh")
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))
from training.common import Run, batches, repeat_factors


def test_factors_follow_the_lvis_rule() -> None:
    # class 0 in 3 of 4 images, class 1 in 1 of 4: threshold 0.5 -> class 1 gets sqrt(2)
    classes = [np.array([0, 1]), np.array([0]), np.array([]), np.array([0, 0])]
    r = repeat_factors(classes, 0.5)
    assert r == pytest.approx([2**0.5, 1.0, 1.0, 1.0])
    assert repeat_factors(classes, 0.0) == pytest.approx([1.0] * 4)


def test_batches_repeat_items_by_their_factor() -> None:
    n = 10
    run = Run(argparse.Namespace(batch=1), np.random.default_rng(0), 0, 0,
              [None] * n, 20000)  # type: ignore[list-item]
    repeats = np.ones(n)
    repeats[3] = 2.5
    seen = np.bincount(np.concatenate([i for _, i in batches(run, repeats)]), minlength=n)
    ratio = seen[3] / np.delete(seen, 3).mean()
    assert ratio == pytest.approx(2.5, rel=0.05)
