"""``hdmap models check`` on the bundled models and on tiny ONNX graphs with planted outputs in
the three detector layouts: the PNG shows the planted boxes in their class colours at their
edges; broken folders, manifests, models and images get their codes, exit 1, no traceback."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from hdmap.cli import app
from hdmap.perception.check import CLASS_COLOURS
from hdmap.perception.manifest import write_manifest
from tests.unit.test_perception import EXPECT, NAMES, _constant_model, _depth_model, _v5, _v8

REPO = Path(__file__).resolve().parents[2]
runner = CliRunner()

# e2e: x1, y1, x2, y2 (input pixels of the 96 x 64 model), score, class; image 192 x 128
E2E = np.array([[[10, 10, 30, 30, 0.9, 1], [50, 20, 60, 30, 0.2, 0],
                 [60, 15, 80, 55, 0.5, 2]]], np.float32)
E2E_EXPECT = {("post", 0.9): (20, 20, 60, 60), ("hydrant", 0.5): (120, 30, 160, 110)}


def check(*args: str) -> tuple[int, dict[str, Any]]:
    r = runner.invoke(app, ["models", "check", *args, "--json"])
    assert "Traceback" not in r.output
    return r.exit_code, json.loads(r.stdout)


def codes(rep: dict[str, Any]) -> list[str]:
    out = [str(p["code"]) for p in rep["problems"]]
    for m in rep["models"]:
        out += [str(p["code"]) for p in m["problems"]]
    return out


def folder(tmp: Path, out: np.ndarray, sub: str = "det", **manifest: Any) -> Path:
    d = tmp / "models" / sub
    d.mkdir(parents=True)
    model = _constant_model(out, d / "model.onnx", [1, 3, 64, 96])
    doc = {"name": sub, "version": "1", "task": "detect", "class_names": NAMES,
           "licence": "test"} | manifest
    write_manifest(d / "manifest.json", model, **doc)
    return tmp / "models"


def image(tmp: Path) -> Path:
    p = tmp / "black.png"
    cv2.imwrite(str(p), np.zeros((128, 192, 3), np.uint8))
    return p


def assert_edges(png: Path, boxes: dict[tuple[str, float], tuple[int, int, int, int]]) -> None:
    """Each planted box's left, right and bottom edges (midpoints) have its class colour,
    where no better-scored box (drawn later, on top) has its outline."""
    img = cv2.imread(str(png))
    assert img is not None and img.shape[:2] == (128, 192)

    def on_outline(x: int, y: int, b: tuple[int, int, int, int]) -> bool:
        near_x = min(abs(x - b[0]), abs(x - b[2])) <= 1 and b[1] - 1 <= y <= b[3] + 1
        near_y = min(abs(y - b[1]), abs(y - b[3])) <= 1 and b[0] - 1 <= x <= b[2] + 1
        return near_x or near_y

    checked = 0
    for (cls, score), (x0, y0, x1, y1) in boxes.items():
        colour = list(CLASS_COLOURS[cls])
        ym, xm = (y0 + y1) // 2, (x0 + x1) // 2
        for x, y in ((x0, ym), (x1, ym), (xm, y1)):
            if any(on_outline(x, y, b) for (_, s), b in boxes.items() if s > score):
                continue
            assert img[y, x].tolist() == colour, (cls, x, y, img[y, x])
            checked += 1
    assert checked >= 2 * len(boxes)
    assert (img[5:15, 170:190] == 0).all()  # away from the boxes: the black image


@pytest.mark.parametrize(("layout", "out", "expect"), [
    ("v5", _v5(), EXPECT), ("v8", _v8(), EXPECT), ("e2e", E2E, E2E_EXPECT)])
def test_planted_boxes_are_drawn_in_each_layout(tmp_path: Path, layout: str, out: np.ndarray,
                                                expect: dict[tuple[str, float],
                                                             tuple[int, int, int, int]]) -> None:
    d = folder(tmp_path, out)
    png = tmp_path / "out.png"
    rc, rep = check(str(d), "--image", str(image(tmp_path)), "--out", str(png))
    assert rc == 0 and rep["ok"] and rep["out"] == str(png)
    (m,) = rep["models"]
    assert m["layout"] == layout and m["classes"] == 3
    counts: dict[str, int] = {}
    for cls, _ in expect:
        counts[cls] = counts.get(cls, 0) + 1
    assert m["found"] == counts
    assert_edges(png, expect)


def test_a_model_folder_itself_and_the_depth_map_beside_the_boxes(tmp_path: Path) -> None:
    d = folder(tmp_path, _v5())
    dd = d / "depth"
    dd.mkdir()
    model = _depth_model(dd / "depth.onnx", 4, [1, 3, 128, 192])
    write_manifest(dd / "manifest.json", model, name="d", version="1", task="depth")
    png = tmp_path / "both.png"
    rc, rep = check(str(d), "--image", str(image(tmp_path)), "--out", str(png))
    assert rc == 0 and sorted(m["task"] for m in rep["models"]) == ["depth", "detect"]
    img = cv2.imread(str(png))
    assert img is not None and img.shape[:2] == (128, 384)  # image, then depth beside it
    # the black image's depth is 10 * 0 + 1 = 1 m everywhere: one colour right of the image
    right = img[10:90, 192 + 10:192 + 180].reshape(-1, 3)
    assert (right == right[0]).all() and right[0].tolist() != [0, 0, 0]
    rc, rep = check(str(dd), "--image", str(image(tmp_path)), "--out", str(png))  # one folder
    assert rc == 0 and rep["models"][0]["valid_fraction"] == 1.0
    assert rep["models"][0]["depth_m_p1_p50_p99"] == [1.0, 1.0, 1.0]


@pytest.mark.parametrize(("case", "code"), [
    ("sha256", "model.sha256_mismatch"), ("incomplete", "model.manifest_incomplete"),
    ("not_json", "model.manifest_unreadable"), ("unknown_layout", "model.unknown_layout"),
    ("ambiguous", "model.ambiguous_layout"), ("coco_names", "model.no_known_classes"),
    ("bad_class_map", "model.bad_class_map"), ("wrong_input", "model.run_failed"),
    ("bad_depth", "model.bad_depth_output"), ("bad_task", "model.bad_task"),
    ("no_names", "model.no_class_names")])
def test_broken_models_get_their_codes(tmp_path: Path, case: str, code: str) -> None:
    kw: dict[str, Any] = {}
    out = _v5()
    if case == "unknown_layout":
        out = np.zeros((1, 10, 9), np.float32)  # fits none of [N,5+3], [4+3,N], [K,6]
    elif case == "ambiguous":
        out, kw = np.zeros((1, 10, 6), np.float32), {"class_names": ["cone"]}
    elif case == "coco_names":
        kw = {"class_names": ["person", "bicycle", "car"]}
    elif case == "bad_class_map":
        kw = {"class_map": {"cone": "traffic_cone"}}
    elif case == "wrong_input":
        kw = {"input": {"width": 128, "height": 64}}  # the graph takes 96 x 64
    elif case == "bad_depth":
        kw = {"task": "depth"}  # a [1, 5] output is no depth map
        out = np.zeros((1, 5), np.float32)
    elif case == "bad_task":
        kw = {"task": "segment"}
    elif case == "no_names":
        kw = {"class_names": []}
    d = folder(tmp_path, out, **kw)
    man = d / "det" / "manifest.json"
    if case == "sha256":
        (d / "det" / "model.onnx").write_bytes((d / "det" / "model.onnx").read_bytes() + b"x")
    elif case == "incomplete":
        doc = json.loads(man.read_text())
        del doc["sha256"]
        man.write_text(json.dumps(doc))
    elif case == "not_json":
        man.write_text("{name: 'det'")
    rc, rep = check(str(d), "--image", str(image(tmp_path)), "--out", str(tmp_path / "o.png"))
    assert rc == 1 and not rep["ok"]
    assert codes(rep) == [code]


def test_folder_and_image_problems(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    rc, rep = check(str(tmp_path / "empty"))
    assert rc == 1 and codes(rep) == ["model.no_manifest"]
    bad = tmp_path / "not-an-image.png"
    bad.write_text("hello")
    rc, rep = check(str(folder(tmp_path, _v5())), "--image", str(bad))
    assert rc == 1 and codes(rep) == ["model.image_unreadable"]


def test_bundled_models_as_a_user_runs_it(tmp_path: Path) -> None:
    png = tmp_path / "check.png"
    r = subprocess.run([sys.executable, "-m", "hdmap", "models", "check", str(REPO / "models"),
                        "--out", str(png), "--json"], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    by_task = {m["task"]: m for m in rep["models"]}
    assert by_task["detect"]["layout"] == "v5" and by_task["detect"]["classes"] == 12
    # the built-in frame: an intersection with traffic lights and their poles
    assert by_task["detect"]["found"].get("traffic_light", 0) >= 2
    assert by_task["detect"]["found"].get("traffic_light_pole", 0) >= 2
    assert by_task["depth"]["valid_fraction"] > 0.9
    img = cv2.imread(str(png))
    assert img is not None and img.shape == (360, 1280, 3)
    # and on the example bundle's first frame, with a table for people
    r = subprocess.run([sys.executable, "-m", "hdmap", "models", "check", str(REPO / "models"),
                        "--image", str(REPO / "tests/data/example_bundle/frames/000000.png"),
                        "--out", str(png)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "hdmap-det-s" in r.stdout and "drawn to" in r.stdout


def test_broken_manifest_from_the_command_line_has_no_traceback(tmp_path: Path) -> None:
    d = folder(tmp_path, _v5())
    (d / "det" / "manifest.json").write_text("[")
    r = subprocess.run([sys.executable, "-m", "hdmap", "models", "check", str(d), "--image",
                        str(image(tmp_path)), "--out", str(tmp_path / "o.png")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 1
    assert "model.manifest_unreadable" in r.stderr and "Traceback" not in r.stderr + r.stdout


from hdmap.perception.coco import COCO  # noqa: E402


def _doc_manifest(title: str) -> dict[str, Any]:
    """The first JSON block after ``title`` in docs/perception.md."""
    text = (REPO / "docs" / "perception.md").read_text()
    block = text[text.index(title):].split("```json\n", 1)[1].split("```", 1)[0]
    doc: dict[str, Any] = json.loads(block)
    return doc


def test_the_documented_ultralytics_manifest_on_an_ultralytics_shaped_graph(
        tmp_path: Path) -> None:
    """[1, 84, N] output, COCO names and imgsz in the metadata as Ultralytics writes them,
    the manifest of docs/perception.md: v8, COCO classes mapped onto ours, the rest dropped."""
    planted = [  # cx, cy, w, h in the 640 x 384 input, COCO class, score
        (100, 100, 20, 50, 9, 0.9),  # traffic light
        (300, 300, 30, 60, 10, 0.8),  # fire hydrant
        (500, 250, 60, 150, 0, 0.7),  # person
        (400, 100, 40, 40, 74, 0.95)]  # clock: none of ours, dropped
    out = np.zeros((1, 84, len(planted)), np.float32)
    for j, (cx, cy, w, h, c, sc) in enumerate(planted):
        out[0, :4, j] = cx, cy, w, h
        out[0, 4 + c, j] = sc
    d = tmp_path / "models" / "yolo11n-coco"
    d.mkdir(parents=True)
    model = _constant_model(out, d / "yolo11n.onnx", ["batch", 3, "h", "w"],
                            names=dict(enumerate(COCO)))
    write_manifest(d / "manifest.json", model, **_doc_manifest("### Detector: an Ultralytics"))
    img = tmp_path / "frame.png"
    cv2.imwrite(str(img), np.zeros((360, 640, 3), np.uint8))  # letterboxed: 12 px pad on top
    png = tmp_path / "out.png"
    rc, rep = check(str(d), "--image", str(img), "--out", str(png))
    assert rc == 0, rep
    (m,) = rep["models"]
    assert m["layout"] == "v8" and m["classes"] == 80 and m["input"] == [640, 384]
    assert m["found"] == {"dynamic_obstacle": 1, "hydrant": 1, "traffic_light": 1}
    assert m["boxes_unmapped"] == 1 and "clock" in m["unmapped"]
    assert m["class_map"]["traffic light"] == "traffic_light"
    assert_edges_640(png, {"traffic_light": (90, 75 - 12, 110, 125 - 12),
                           "hydrant": (285, 270 - 12, 315, 330 - 12)})


def assert_edges_640(png: Path, boxes: dict[str, tuple[int, int, int, int]]) -> None:
    img = cv2.imread(str(png))
    assert img is not None and img.shape[:2] == (360, 640)
    for cls, (x0, y0, x1, y1) in boxes.items():
        assert img[(y0 + y1) // 2, x0].tolist() == list(CLASS_COLOURS[cls])
        assert img[y1, (x0 + x1) // 2].tolist() == list(CLASS_COLOURS[cls])


def test_the_documented_depth_manifest_reads(tmp_path: Path) -> None:
    doc = _doc_manifest("### Depth: Depth Anything V2")
    d = tmp_path / "da2"
    d.mkdir()
    model = _depth_model(d / "da2.onnx", 3, [1, 3, "h", "w"])  # [B, H, W] like DA-V2
    write_manifest(d / "manifest.json", model, **doc)
    img = tmp_path / "frame.png"
    cv2.imwrite(str(img), np.full((360, 640, 3), 128, np.uint8))
    rc, rep = check(str(d), "--image", str(img), "--out", str(tmp_path / "o.png"))
    assert rc == 0, rep
    (m,) = rep["models"]
    assert m["input"] == [924, 518]
    # ImageNet-normalised red channel of grey 128: (128/255 - 0.485) / 0.229, depth 10 x + 1
    expect = 10 * (128 / 255 - 0.485) / 0.229 + 1
    np.testing.assert_allclose(m["depth_m_p1_p50_p99"], [round(expect, 2)] * 3, atol=0.011)
