"""The detector's training loss (scripts/training/detloss.py): CIoU against a hand-worked
answer, and which pyramid level a box trains."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

torch = pytest.importorskip("torch", reason="the train extra is installed by scripts/test.sh")
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))
from training.detloss import ciou, loss  # noqa: E402


def test_ciou_matches_the_worked_example() -> None:
    # a: x 8..12, y 6..14; b: x 8.5..13.5, y 6..12 -> IoU 21/41, hull diagonal^2 94.25,
    # centre distance^2 2, aspect term v = 4/pi^2 (atan(5/6) - atan(1/2))^2
    a, b = torch.tensor([[10.0, 10, 4, 8]]), torch.tensor([[11.0, 9, 5, 6]])
    iou = 21 / 41
    v = 4 / math.pi**2 * (math.atan(5 / 6) - math.atan(0.5)) ** 2
    expected = iou - 2 / 94.25 - v / (v + 1 - iou) * v
    assert float(ciou(a, b)[0]) == pytest.approx(expected, abs=1e-6)
    assert float(ciou(a, a)[0]) == pytest.approx(1.0)  # no NaN for identical boxes


def _levels_trained(box_wh: tuple[float, float], level_by: str, margin: float = 1.0) -> list[int]:
    """The levels whose box channels get a gradient from one ground-truth box."""
    outs = [torch.zeros(1, 5 + 2, 384 // s, 640 // s, requires_grad=True) for s in (8, 16, 32)]
    target = torch.tensor([[0.0, 320.0, 192.0, *box_wh]])
    total, _ = loss(outs, [target], nc=2, level_by=level_by, level_margin=margin)
    total.backward()
    return [k for k, o in enumerate(outs) if o.grad is not None and o.grad[0, :4].abs().sum() > 0]


def test_the_level_follows_the_longer_side_or_the_area() -> None:
    assert _levels_trained((6.0, 86.0), "area") == [0]  # sqrt(6 x 86) = 22.7 < 48
    assert _levels_trained((6.0, 86.0), "long") == [1]  # longer side 86 in [48, 128)


def test_a_box_near_a_boundary_trains_both_levels_with_a_margin() -> None:
    assert _levels_trained((40.0, 40.0), "area") == [0]
    assert _levels_trained((40.0, 40.0), "area", margin=1.5) == [0, 1]  # 40 > 48 / 1.5
    assert _levels_trained((200.0, 200.0), "area", margin=1.5) == [2]


def test_the_default_trains_a_mid_sized_box_at_two_levels() -> None:
    outs = [torch.zeros(1, 7, 384 // s, 640 // s, requires_grad=True) for s in (8, 16, 32)]
    loss(outs, [torch.tensor([[0.0, 320.0, 192.0, 10.0, 40.0]])], nc=2)[0].backward()
    assert [bool(o.grad[0, :4].abs().sum() > 0) for o in outs] == [True, True, False]


def test_distillation_is_zero_at_the_teacher_and_pulls_towards_it() -> None:
    from training.detloss import distillation

    torch.manual_seed(0)
    teacher = [torch.randn(2, 17, h, w) for h, w in ((8, 10), (4, 5), (2, 3))]
    assert float(distillation([t.clone() for t in teacher], teacher)) == pytest.approx(0, abs=1e-5)
    student = [(t + 0.5 * torch.randn_like(t)).requires_grad_(True) for t in teacher]
    before = distillation(student, teacher)
    assert float(before.detach()) > 0.01
    before.backward()
    with torch.no_grad():  # one gradient step moves the student towards the teacher
        moved = [s - 0.5 * s.grad for s in student]  # type: ignore[operator]
    assert float(distillation(moved, teacher)) < float(before)
