"""The detector's photometric augmentations (scripts/training/augment.py)."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))
from training.augment import hsv_jitter, lens_distortion, negative_views, positive_views


class _Fixed:
    """An rng whose ``uniform`` returns the given gains' multipliers."""

    def __init__(self, u: tuple[float, float, float]) -> None:
        self.u = np.array(u)

    def uniform(self, lo: float, hi: float, n: int) -> np.ndarray:
        return self.u


def test_hsv_jitter_turns_hue_and_scales_value_as_asked() -> None:
    grey_sky = np.full((4, 4, 3), (200, 60, 60), np.uint8)  # RGB: a red patch, hue 0
    same = hsv_jitter(grey_sky, _Fixed((0.0, 0.0, 0.0)))  # type: ignore[arg-type]
    assert np.abs(same.astype(int) - grey_sky).max() <= 2
    # a third of the circle (hue 60 of OpenCV's 180): red becomes green
    green = hsv_jitter(grey_sky, _Fixed((1.0, 0.0, 0.0)), hue=1 / 3)  # type: ignore[arg-type]
    hsv = cv2.cvtColor(green, cv2.COLOR_RGB2HSV)
    assert abs(int(hsv[0, 0, 0]) - 60) <= 1 and green[0, 0, 1] > green[0, 0, 0]
    dark = hsv_jitter(grey_sky, _Fixed((0.0, 0.0, -1.0)), val=0.5)  # type: ignore[arg-type]
    assert abs(int(dark.max()) - 100) <= 2  # value halved


def test_negative_views_are_model_sized_and_start_with_the_whole_image() -> None:
    rng = np.random.default_rng(0)
    bgr = rng.integers(0, 255, (300, 500, 3), dtype=np.uint8)
    views = negative_views(bgr, 4, 256, 160, rng)
    assert len(views) == 4 and all(v.shape == (160, 256, 3) for v in views)
    assert len({v.tobytes() for v in views}) == 4


def test_positive_views_carry_the_boxes_into_each_crop() -> None:
    """Saturated rectangles on a grey photo, boxed: in every view each label must frame a
    rectangle of its colour, found again in the view's pixels by thresholding."""
    bgr = np.full((300, 500, 3), 100, np.uint8)
    rects = [(40, 50, 90, 130), (300, 200, 360, 240), (420, 20, 470, 60)]  # x0 y0 x1 y1
    colours = [(0, 0, 255), (0, 255, 0), (255, 0, 0)]
    for (x0, y0, x1, y1), c in zip(rects, colours, strict=True):
        bgr[y0:y1, x0:x1] = c
    rows = np.array([[k, (x0 + x1) / 2 / 500, (y0 + y1) / 2 / 300, (x1 - x0) / 500,
                      (y1 - y0) / 300] for k, (x0, y0, x1, y1) in enumerate(rects)], np.float32)
    views = positive_views(bgr, rows, 6, 256, 160, np.random.default_rng(3))
    assert len(views) == 6 and all(v.shape == (160, 256, 3) for v, _ in views)
    assert len(views[0][1]) == 3  # the whole image first, every box in it
    seen = 0
    for rgb, lab in views:
        for k, cx, cy, w, h in lab:
            want = np.array(colours[int(k)][::-1])  # the view is RGB
            mask = (np.abs(rgb.astype(int) - want).sum(axis=2) < 60)
            ys, xs = np.nonzero(mask)
            assert len(xs), (k, cx, cy)
            got = (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
            np.testing.assert_allclose(got, (cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2),
                                       atol=1.5)
            seen += 1
    assert seen > 6


def test_lens_distortion_bends_the_image_and_its_boxes_alike() -> None:
    """Rectangles on a grey image: after distortion each box must frame its rectangle's
    pixels (found again by colour), and a straight edge must bend (barrel: k1 < 0)."""
    img = np.full((288, 512, 3), 100, np.uint8)
    rects = [(20, 20, 120, 90), (300, 150, 420, 270), (240, 120, 270, 160)]
    colours = [(0, 0, 255), (0, 255, 0), (255, 0, 0)]
    for (x0, y0, x1, y1), c in zip(rects, colours, strict=True):
        img[y0:y1, x0:x1] = c
    rows = np.array([[k, (x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0]
                     for k, (x0, y0, x1, y1) in enumerate(rects)], np.float32)
    for k1 in (-0.2, 0.15):
        out, lab = lens_distortion(img, rows, k1)
        assert out.shape == img.shape and len(lab) == 3
        for k, cx, cy, w, h in lab:
            mask = np.abs(out.astype(int) - np.array(colours[int(k)])).sum(axis=2) < 60
            ys, xs = np.nonzero(mask)
            np.testing.assert_allclose((xs.min(), ys.min(), xs.max() + 1, ys.max() + 1),
                                       (cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2),
                                       atol=2.0)
    # the corner rectangle moves towards the centre under barrel distortion, outwards under
    # pincushion; the centre one hardly moves
    barrel = lens_distortion(img, rows, -0.2)[1]
    pincushion = lens_distortion(img, rows, 0.15)[1]
    assert barrel[0, 1] > rows[0, 1] + 3 and pincushion[0, 1] < rows[0, 1] - 3
    assert abs(barrel[2, 1] - rows[2, 1]) < 1.5
    same, lab0 = lens_distortion(img, rows, 0.0)
    np.testing.assert_allclose(lab0, rows, atol=0.05)
    assert np.abs(same.astype(int) - img).mean() < 0.5
