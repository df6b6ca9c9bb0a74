"""The evidence images' pieces (hdmap.pipeline.evidence) on constructed images with known
answers: the blur of dynamic boxes, crops, downscaling and where a missed object projects."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from hdmap.bundle.fs import DirFS, Limits
from hdmap.bundle.model import Frames, Session
from hdmap.geo.geodesy import geodetic_from_ned
from hdmap.mapping.types import Observation, Params
from hdmap.perception.detector import Detector
from hdmap.perception.ensemble import DetectorSet
from hdmap.perception.manifest import load_manifest
from hdmap.pipeline.evidence import (
    EvidenceOptions,
    blur_boxes,
    collect_evidence,
    crop,
    downscale,
    encode_jpeg,
    miss_image,
    project_miss,
)
from hdmap.ports import FULLY_DETECTED, Detections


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


def _frames_session(tmp: Path, n: int) -> Session:
    """``n`` image frames, 400 x 200: red 153 (the COCO-like models' planted score 0.6) over
    an 8 px black-and-white checkerboard in blue and green (any blur erases it)."""
    yy, xx = np.mgrid[0:200, 0:400]
    img = np.zeros((200, 400, 3), np.uint8)
    img[((yy // 8 + xx // 8) % 2) == 0, :2] = 255
    img[..., 2] = 153
    names = []
    for i in range(n):
        names.append(f"frames/{i:03d}.png")
        (tmp / "frames").mkdir(exist_ok=True)
        cv2.imwrite(str(tmp / names[-1]), img)
    t_ns = 1_780_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 200_000_000
    frames = Frames(name="frames", file="frames.csv", t_ns=t_ns,
                    line=np.arange(2, n + 2, dtype=np.int64), files=names,
                    fs=DirFS(tmp, Limits()))
    return Session("native", str(tmp), {"session_id": "s-blur"}, frames=frames)


def test_no_evidence_image_comes_from_a_frame_the_strided_person_detector_skipped(
        tmp_path: Path) -> None:
    """Two detectors as the bundled models run: a traffic-light one on every keyframe and
    a person one (the real-image COCO model's part) on every 3rd. Every image stored comes
    from a keyframe both ran on, and the person's box is blurred in every view."""
    from tests.unit.test_real_detector import _coco_like

    light = np.array([[10, 5, 20, 25, 0, 2]], np.float32)  # model px (100 x 50): x4 image
    person = np.array([[50, 10, 80, 45, 0, 0]], np.float32)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    dets = DetectorSet([Detector(load_manifest(_coco_like(tmp_path / "a", light,
                                                          serves=["traffic_light"]))),
                        Detector(load_manifest(_coco_like(tmp_path / "b", person,
                                                          serves=["dynamic_obstacle"])))],
                       every=[1, 3])
    session = _frames_session(tmp_path, 12)
    assert session.frames is not None
    keys = np.arange(12, dtype=np.int64)
    images = [session.frames.image(int(f)) for f in keys]
    found = dets(images, range(len(keys)))
    frame = np.concatenate([np.full(len(b.name), f, np.int64)
                            for f, b in zip(keys, found, strict=True)])
    raw = Detections(frame, np.concatenate([b.name for b in found]).astype("<U32"),
                     np.concatenate([b.score for b in found]).astype(np.float64),
                     np.concatenate([b.xyxy for b in found]).astype(np.float64),
                     np.full(len(frame), 10.0),
                     {FULLY_DETECTED: [int(f) for p, f in enumerate(keys) if dets.runs_all(p)]})
    assert sorted(set(raw.frame[raw.cls == "dynamic_obstacle"].tolist())) == [0, 3, 6, 9]
    det = raw.select(raw.cls == "traffic_light")
    assert len(det) == 12
    where = (51.0, -114.0, 1000.0)
    llh = np.tile(np.array(where), (len(det), 1))
    det = Detections(det.frame, det.cls, det.confidence,
                     det.box_xyxy + np.arange(len(det))[::-1, None] * np.array([0, 0, 0, 1.0]),
                     det.depth_m, det.meta)  # the largest box on frame 0: its crop's frame
    obs = [Observation("o-1", "s-blur", "", int(session.frames.t_ns[0]), "traffic_light",
                       where)]
    ev = collect_evidence(session, keys, raw, det, llh, obs, Params(), EvidenceOptions())
    skipped = {int(f) for f in keys if int(f) % 3}
    assert [v["frame"] for v in ev.views] == [0, 6]  # views: only frames both detectors ran
    assert not skipped & {int(o["frame"]) for o in ev.observations}
    assert {o["keyframe"] for o in ev.observations} <= {v["name"] for v in ev.views}
    assert set(ev.images) == {"crop-0", "view-0", "view-6"}
    original = images[0]
    for v in ev.views:
        got = cv2.imdecode(np.frombuffer(ev.images[v["name"]], np.uint8), cv2.IMREAD_COLOR)
        s = float(v["scale"])
        u0, v0, u1, v1 = (round(x * s) for x in (200 + 8, 40 + 8, 320 - 8, 180 - 8))
        inside = cv2.cvtColor(got, cv2.COLOR_BGR2GRAY).astype(int)[v0:v1, u0:u1]
        plain = cv2.cvtColor(downscale(original, 256)[0], cv2.COLOR_BGR2GRAY).astype(int)
        assert np.abs(np.diff(plain[v0:v1, u0:u1], axis=1)).mean() > 20  # readable there
        assert np.abs(np.diff(inside, axis=1)).mean() < 5, v["name"]  # blurred in the view
        outside = cv2.cvtColor(got, cv2.COLOR_BGR2GRAY).astype(int)[:, :u0 - 10]
        assert np.abs(np.diff(outside, axis=1)).mean() > 20  # the rest is left sharp
    # one detector on every frame (no FULLY_DETECTED in meta): every keyframe may be used
    one = Detections(raw.frame, raw.cls, raw.confidence, raw.box_xyxy, raw.depth_m)
    assert [v["frame"] for v in collect_evidence(session, keys, one, det, llh, obs, Params(),
                                                 EvidenceOptions()).views] == [0, 5, 10]


def test_a_detector_set_says_where_every_detector_runs(tmp_path: Path) -> None:
    from tests.unit.test_real_detector import _coco_like

    det = Detector(load_manifest(_coco_like(tmp_path, np.zeros((1, 6), np.float32))))
    s = DetectorSet([det, det], every=[2, 3])
    assert [p for p in range(13) if s.runs_all(p)] == [0, 6, 12]
