"""The evidence images' pieces (hdmap.pipeline.evidence) on constructed images with known
answers: the blur of dynamic boxes, crops, downscaling and where a missed object projects."""

from __future__ import annotations

import cv2
import numpy as np

from hdmap.geo.geodesy import geodetic_from_ned
from hdmap.pipeline.evidence import (
    blur_boxes,
    crop,
    downscale,
    encode_jpeg,
    miss_image,
    project_miss,
)


def _texture(h: int = 240, w: int = 320) -> np.ndarray:
    """A fine checkerboard (2 px) in colour: any blur changes it."""
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.zeros((h, w, 3), np.uint8)
    img[((yy // 2 + xx // 2) % 2) == 0] = (255, 255, 255)
    img[..., 2] = (xx * 255 // w).astype(np.uint8)
    return img


def test_the_blur_changes_the_pixels_inside_a_dynamic_box_and_not_outside() -> None:
    img = _texture()
    box = np.array([[100.0, 60.0, 180.0, 200.0]])
    out = blur_boxes(img, box)
    inside = np.zeros(img.shape[:2], bool)
    inside[60:200, 100:180] = True
    assert np.array_equal(out[~inside], img[~inside])  # outside: untouched, bit for bit
    diff = np.abs(out.astype(int) - img.astype(int)).sum(axis=2)
    assert (diff[inside] > 0).mean() > 0.9  # inside: nearly every pixel changed
    # and the checkerboard's detail is gone: neighbouring pixels are alike
    grey = cv2.cvtColor(out, cv2.COLOR_BGR2GRAY).astype(int)[60:200, 100:180]
    assert np.abs(np.diff(grey, axis=1)).mean() < 10
    assert np.abs(np.diff(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(int)[60:200, 100:180],
                          axis=1)).mean() > 50
    assert np.array_equal(img, _texture())  # the input is left as it was


def test_boxes_are_clipped_and_tiny_or_empty_ones_change_nothing() -> None:
    img = _texture()
    assert np.array_equal(blur_boxes(img, np.empty((0, 4))), img)
    assert np.array_equal(blur_boxes(img, np.array([[10.0, 10.0, 11.0, 11.0]])), img)
    out = blur_boxes(img, np.array([[-50.0, -50.0, 40.0, 30.0]]))  # off the corner
    assert not np.array_equal(out[:30, :40], img[:30, :40])
    assert np.array_equal(out[30:], img[30:]) and np.array_equal(out[:, 40:], img[:, 40:])


def test_a_crop_has_its_margin_and_a_long_side_of_at_most_256() -> None:
    img = np.zeros((1080, 1920, 3), np.uint8)
    small = crop(img, np.array([900.0, 300.0, 1000.0, 700.0]), 0.25, 256)
    # 100 x 400 grown by 25 % of each side on each side: 150 x 600 -> 64 x 256
    assert small.shape[:2] == (256, 64)
    tiny = crop(img, np.array([10.0, 10.0, 30.0, 20.0]), 0.25, 256)
    assert tiny.shape[:2] == (16, 30)  # 7.5-22.5 rounded outward; small ones not blown up
    k, s = downscale(img, 320)
    assert k.shape[:2] == (180, 320) and abs(s - 1 / 6) < 1e-9
    assert encode_jpeg(k, 70)[:3] == b"\xff\xd8\xff"


def test_a_missed_object_projects_where_it_should_be_and_says_why() -> None:
    K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    cam = np.array([51.0, -114.0, 1000.0])
    # camera looking north: x right = east, y down, z forward = north
    R = np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]])  # ned_from_camera columns
    ahead = tuple(geodetic_from_ned(np.array([20.0, 2.0, 0.0]), cam).tolist())
    w = project_miss(ahead, "post", cam, R, K, 320, 240, 30.0, None, 0)
    assert abs(w.u - (160 + 300 * 2 / 20)) < 0.5 and abs(w.v - 120) < 0.5
    assert w.in_range and w.in_view and not w.occluded and abs(w.range_m - 20.1) < 0.1
    far = tuple(geodetic_from_ned(np.array([45.0, 0.0, 0.0]), cam).tolist())
    assert not project_miss(far, "post", cam, R, K, 320, 240, 30.0, None, 0).in_range
    behind = tuple(geodetic_from_ned(np.array([-10.0, 0.0, 0.0]), cam).tolist())
    assert not project_miss(behind, "post", cam, R, K, 320, 240, 30.0, None, 0).in_view
    view = encode_jpeg(np.full((120, 160, 3), 128, np.uint8), 90)
    data, width, height = miss_image(view, 0.5, w, "post", 80)
    drawn = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert (width, height) == (160, 120) and drawn.shape[:2] == (120, 160)
    u, v = round(w.u * 0.5), round(w.v * 0.5)
    ring = drawn[v - 9:v + 10, u - 9:u + 10].astype(int)
    assert (ring[..., 2] - ring[..., 1] > 80).any()  # a red ring around the spot
