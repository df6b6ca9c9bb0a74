"""Perception adapters on tiny ONNX graphs (onnx.helper) whose outputs are known tensors:
every detector layout decodes to exact boxes, depth ranks and normalisations come out right,
broken models and sha256 mismatches are clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from hdmap.perception.depth import DepthModel, depth_at_boxes
from hdmap.perception.detector import Detector, letterbox, recognise_layout
from hdmap.perception.ground import ground_depth
from hdmap.perception.manifest import ModelError, load_manifest, write_manifest

NAMES = ["cone", "post", "hydrant"]


def _constant_model(out: np.ndarray, path: Path, in_shape: list[object],
                    names: dict[int, str] | None = None) -> Path:
    """input [B, 3, H, W] -> the constant ``out`` ([1, ...]) repeated over the batch."""
    const = numpy_helper.from_array(out.astype(np.float32), "k")
    zero = numpy_helper.from_array(np.zeros(1, np.float32), "zero")
    nodes = [helper.make_node("ReduceMean", ["images"], ["m"], keepdims=1, axes=[1, 2, 3]),
             helper.make_node("Mul", ["m", "zero"], ["m0"]),
             helper.make_node("Reshape", ["m0", "shape"], ["m1"]),
             helper.make_node("Add", ["m1", "k"], ["output0"])]
    shape = numpy_helper.from_array(np.array([-1] + [1] * (out.ndim - 1), np.int64), "shape")
    g = helper.make_graph(nodes, "const", [helper.make_tensor_value_info(
        "images", TensorProto.FLOAT, in_shape)], [helper.make_tensor_value_info(
            "output0", TensorProto.FLOAT, None)], [const, zero, shape])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    if names is not None:
        helper.set_model_props(m, {"names": str(names), "imgsz": "[64, 96]", "stride": "32"})
    onnx.save(m, path)
    return path


def _manifest(tmp: Path, model: Path, **kw: object) -> Path:
    doc = {"name": "t", "version": "1", "task": "detect", "class_names": NAMES,
           "licence": "test"} | kw
    write_manifest(tmp / "m.json", model, **doc)
    return tmp / "m.json"


# input pixels (model is 96 x 64); the test image is 192 x 128: letterbox ratio 0.5, no pad
BOXES = [  # cx, cy, w, h, objectness, class scores
    (20, 20, 10, 10, 0.9, (0.1, 0.8, 0.1)),  # post 0.72: kept
    (21, 21, 10, 10, 0.9, (0.1, 0.6, 0.1)),  # post 0.54 overlapping: suppressed by NMS
    (21, 20, 10, 10, 0.9, (0.0, 0.1, 0.7)),  # hydrant 0.63 overlapping: other class, kept
    (60, 40, 8, 16, 0.5, (0.5, 0.0, 0.0)),  # cone 0.25: under 0.3, dropped
    (70, 30, 6, 12, 1.0, (0.45, 0.0, 0.0)),  # cone 0.45: kept
]
EXPECT = {  # (class, score) -> xyxy in the original 192 x 128 image
    ("post", 0.72): (30, 30, 50, 50), ("hydrant", 0.63): (32, 30, 52, 50),
    ("cone", 0.45): (134, 48, 146, 72)}


def _v5() -> np.ndarray:
    return np.array([[cx, cy, w, h, o, *c] for cx, cy, w, h, o, c in BOXES])[None]


def _v8() -> np.ndarray:
    return np.array([[cx, cy, w, h, *(o * np.array(c))] for cx, cy, w, h, o, c in BOXES]).T[None]


def _check(boxes: object) -> None:
    got = {(str(n), round(float(s), 2)): tuple(np.round(b).astype(int))
           for n, s, b in zip(boxes.name, boxes.score, boxes.xyxy, strict=True)}  # type: ignore[attr-defined]
    assert got == EXPECT


@pytest.mark.parametrize("layout", ["v5", "v8"])
def test_yolo_layouts_decode_exactly(tmp_path: Path, layout: str) -> None:
    out = _v5() if layout == "v5" else _v8()
    model = _constant_model(out, tmp_path / "d.onnx", [1, 3, 64, 96])
    det = Detector(load_manifest(_manifest(tmp_path, model)))
    assert recognise_layout(tuple(out.shape), 3) == layout
    (boxes,) = det([np.zeros((128, 192, 3), np.uint8)])
    _check(boxes)


def test_end_to_end_layout_and_letterbox_padding(tmp_path: Path) -> None:
    # image 96 x 48 into 96 x 64: ratio 1, 8 rows of padding on top
    out = np.array([[[10, 18, 30, 38, 0.9, 1], [50, 20, 60, 30, 0.2, 0],
                     [40, 8, 80, 56, 0.5, 2]]], np.float32)
    model = _constant_model(out, tmp_path / "e.onnx", [1, 3, 64, 96])
    det = Detector(load_manifest(_manifest(tmp_path, model)))
    (b,) = det([np.zeros((48, 96, 3), np.uint8)])
    assert b.name.tolist() == ["post", "hydrant"]
    np.testing.assert_allclose(b.xyxy, [[10, 10, 30, 30], [40, 0, 80, 48]])
    assert det.layout is None and recognise_layout(out.shape, 3) == "e2e"


def test_metadata_names_dynamic_input_and_batches(tmp_path: Path) -> None:
    model = _constant_model(_v5(), tmp_path / "m.onnx", ["batch", 3, "h", "w"],
                            names=dict(enumerate(NAMES)))
    write_manifest(tmp_path / "m.json", model, name="t", version="1", task="detect")
    det = Detector(load_manifest(tmp_path / "m.json"))
    assert det.names == NAMES and (det.width, det.height) == (96, 64)
    out = det([np.zeros((128, 192, 3), np.uint8)] * 3)
    assert len(out) == 3
    for b in out:
        _check(b)


def test_class_mapping_and_unmapped_names(tmp_path: Path) -> None:
    model = _constant_model(_v5(), tmp_path / "d.onnx", [1, 3, 64, 96])
    m = _manifest(tmp_path, model, class_names=["traffic_cone", "bollard", "fire"],
                  class_map={"traffic_cone": "cone", "bollard": "post"})
    (b,) = Detector(load_manifest(m))([np.zeros((128, 192, 3), np.uint8)])
    assert sorted(b.name.tolist()) == ["", "cone", "post"]  # 'fire' maps to none of ours


def test_broken_models_are_clear_errors(tmp_path: Path) -> None:
    model = _constant_model(_v5(), tmp_path / "d.onnx", [1, 3, 64, 96])
    m = _manifest(tmp_path, model)
    model.write_bytes(model.read_bytes()[:-7] + b"garbage")
    with pytest.raises(ModelError) as e:
        load_manifest(m)
    assert e.value.problem.code == "model.sha256_mismatch"
    write_manifest(m, model, name="t", version="1", task="detect", class_names=NAMES)
    with pytest.raises(ModelError) as e:
        Detector(load_manifest(m))
    assert e.value.problem.code == "model.unreadable"
    m.write_text(json.dumps({"name": "t"}))
    with pytest.raises(ModelError) as e:
        load_manifest(m)
    assert e.value.problem.code == "model.manifest_incomplete"


def test_letterbox_pads_with_114() -> None:
    img, lb = letterbox(np.zeros((100, 200, 3), np.uint8), 64, 64)
    assert img.shape == (64, 64, 3) and lb.ratio == 0.32 and lb.top == 16
    assert (img[:16] == 114).all() and (img[16:48] == 0).all() and (img[48:] == 114).all()


def _depth_model(path: Path, rank: int, in_shape: list[object]) -> Path:
    """depth = 10 * channel 0 of the normalised input + 1, as [B,1,H,W] or [B,H,W]."""
    inits = [numpy_helper.from_array(np.array(v, np.int64), n) for n, v in (
        ("s0", [0]), ("s1", [1]), ("ax", [1]))] + [
        numpy_helper.from_array(np.array([10.0], np.float32), "ten"),
        numpy_helper.from_array(np.array([1.0], np.float32), "one")]
    nodes = [helper.make_node("Slice", ["x", "s0", "s1", "ax"], ["c0"]),
             helper.make_node("Mul", ["c0", "ten"], ["c1"]),
             helper.make_node("Add", ["c1", "one"], ["d4" if rank == 4 else "d"])]
    if rank == 3:
        nodes[-1] = helper.make_node("Add", ["c1", "one"], ["d4"])
        nodes.append(helper.make_node("Squeeze", ["d4", "ax"], ["depth"]))
    else:
        nodes.append(helper.make_node("Identity", ["d4"], ["depth"]))
    g = helper.make_graph(nodes, "depth", [helper.make_tensor_value_info(
        "x", TensorProto.FLOAT, in_shape)], [helper.make_tensor_value_info(
            "depth", TensorProto.FLOAT, None)], inits)
    onnx.save(helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)]), path)
    return path


@pytest.mark.parametrize(("rank", "norm"), [
    (4, {"scale": "0-1"}), (3, {"scale": "0-1"}),
    (4, {"scale": "0-255", "mean": [100, 0, 0], "std": [50, 1, 1]}),
    (3, {"scale": "0-1", "mean": [0.485, 0.456, 0.406], "std": [0.229, 0.224, 0.225]})])
def test_depth_ranks_and_normalisations(tmp_path: Path, rank: int, norm: dict[str, object],
                                        ) -> None:
    model = _depth_model(tmp_path / "d.onnx", rank, [1, 3, 48, 64])
    write_manifest(tmp_path / "d.json", model, name="d", version="1", task="depth",
                   normalization=norm)
    dm = DepthModel(load_manifest(tmp_path / "d.json"))
    img = np.zeros((48, 64, 3), np.uint8)
    img[..., 2] = 200  # red channel (BGR order in, RGB to the model)
    got = dm(img)
    r = 200.0 if norm["scale"] == "0-255" else 200 / 255
    mean, std = (norm.get("mean") or [0, 0, 0])[0], (norm.get("std") or [1, 1, 1])[0]
    expect = 10 * (r - mean) / std + 1  # type: ignore[operator]
    assert got.shape == (48, 64)
    if 0.2 <= expect <= 80:
        np.testing.assert_allclose(got, expect, rtol=1e-5)
    else:
        assert np.isnan(got).all()  # outside the trusted range


def test_dynamic_depth_input_rounds_to_multiple_and_resizes_back(tmp_path: Path) -> None:
    model = _depth_model(tmp_path / "d.onnx", 4, [1, 3, "h", "w"])
    write_manifest(tmp_path / "d.json", model, name="d", version="1", task="depth",
                   input={"multiple": 14})
    dm = DepthModel(load_manifest(tmp_path / "d.json"))
    assert dm.input_size(100, 60) == (98, 56)
    img = np.full((60, 100, 3), 128, np.uint8)
    d = dm(img)
    assert d.shape == (60, 100)
    np.testing.assert_allclose(d, 10 * 128 / 255 + 1, rtol=1e-4)


def test_depth_at_boxes_window_and_centre() -> None:
    d = np.full((20, 20), 10.0, np.float32)
    d[10, 10] = 50.0  # one odd pixel at the centre
    d[9, 9] = np.nan
    box = np.array([[8, 8, 12, 12]])
    assert depth_at_boxes(d, box, window=5)[0] == 10.0
    assert depth_at_boxes(d, box, mode="center")[0] == 50.0


def test_ground_ranging_known_answer() -> None:
    K = np.array([[500.0, 0, 320], [0, 500.0, 180], [0, 0, 1]])
    level_north = np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]])
    # camera 1.5 m up: the ground 10 m ahead is 75 px below the principal point
    box = np.array([[300, 200, 340, 180 + 75.0]])
    assert ground_depth(box, K, level_north, 1.5)[0] == pytest.approx(10.0)
    assert np.isnan(ground_depth(np.array([[300, 100, 340, 170.0]]), K, level_north, 1.5)[0])
    # pitched down 10 degrees: the same pixel meets the ground nearer
    c, s = np.cos(np.radians(10)), np.sin(np.radians(10))
    pitched = level_north @ np.array([[1, 0, 0], [0, c, s], [0, -s, c]])  # optical axis down
    assert ground_depth(box, K, pitched, 1.5)[0] < 10.0
