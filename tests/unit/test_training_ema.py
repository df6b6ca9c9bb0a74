"""The weight average the training scripts export (scripts/training/common.py: Ema)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

torch = pytest.importorskip("torch", reason="the train extra is installed by scripts/test.sh")
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))
from training.common import Ema  # noqa: E402


def _model() -> torch.nn.Module:
    torch.manual_seed(0)
    return torch.nn.Sequential(torch.nn.Conv2d(1, 2, 1), torch.nn.BatchNorm2d(2))


def test_average_follows_the_known_recurrence() -> None:
    m = _model()
    ema = Ema(m, decay=0.9, ramp=2.0)
    w0 = m[0].weight.detach().clone()
    expected = w0.clone()
    for k in range(1, 4):
        with torch.no_grad():
            m[0].weight.add_(1.0)
        ema.update(m)
        d = 0.9 * (1 - math.exp(-k / 2.0))
        expected = d * expected + (1 - d) * m[0].weight.detach()
    assert torch.allclose(ema.model[0].weight, expected, atol=1e-6)
    assert not torch.allclose(ema.model[0].weight, m[0].weight)  # it lags the live weights


def test_buffers_are_averaged_and_counters_copied() -> None:
    m = _model()
    ema = Ema(m, decay=0.0)  # decay 0: the average is the live model
    m.train()
    m(torch.randn(4, 1, 3, 3) * 5 + 2)
    ema.update(m)
    bn, bn_ema = m[1], ema.model[1]
    assert torch.equal(bn_ema.running_mean, bn.running_mean)
    assert int(bn_ema.num_batches_tracked) == 1
    assert all(not p.requires_grad for p in ema.model.parameters())
