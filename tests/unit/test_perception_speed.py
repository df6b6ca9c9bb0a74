"""The speed changes to perception and frame decoding change no value: the detector's input
blob and the depth model's input are bit-for-bit the old formulas, keyframes read with
grab() are the frames a plain sequential read() gives, and onnxruntime's pool does not spin."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from hdmap.bundle.fs import DirFS, Limits
from hdmap.bundle.images import iter_frames
from hdmap.bundle.model import Frames
from hdmap.errors import BundleError
from hdmap.perception.depth import normalise
from hdmap.perception.detector import letterbox, to_blob
from hdmap.perception.manifest import Manifest, Normalization
from hdmap.perception.onnx import models_dir
from hdmap.perception.runtime import open_session


def _images(n: int, h: int, w: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for _ in range(n)]


@pytest.mark.parametrize("size", [(360, 640), (128, 192), (480, 640)])
def test_blob_is_the_old_formula_bit_for_bit(size: tuple[int, int]) -> None:
    boxed = [letterbox(im, 640, 384)[0] for im in _images(3, *size)]
    old = np.ascontiguousarray((np.stack([b[..., ::-1] for b in boxed]).astype(np.float32)
                                / 255.0).transpose(0, 3, 1, 2))
    new = to_blob(boxed)
    assert new.dtype == np.float32 and new.flags.c_contiguous and new.shape == old.shape
    assert np.array_equal(new.view(np.uint32), old.view(np.uint32))


def _old_normalise(bgr: np.ndarray, n: Normalization) -> np.ndarray:
    img = bgr[..., ::-1] if n.color == "rgb" else bgr
    x = img.astype(np.float32)
    if n.scale == "0-1":
        x /= 255.0
    x = ((x - np.array(n.mean, np.float32)) / np.array(n.std, np.float32)).astype(np.float32)
    return np.ascontiguousarray(x.transpose(2, 0, 1))


@pytest.mark.parametrize("norm", [
    Normalization("0-1", (0.0, 0.0, 0.0), (1.0, 1.0, 1.0), "rgb"),
    Normalization("0-1", (0.485, 0.456, 0.406), (0.229, 0.224, 0.225), "rgb"),
    Normalization("0-255", (103.5, 116.3, 123.7), (1.0, 1.0, 1.0), "bgr"),
    Normalization("0-255", (0.0, 0.0, 0.0), (58.4, 57.1, 57.4), "bgr")])
def test_depth_input_is_the_old_formula_bit_for_bit(norm: Normalization) -> None:
    m = Manifest("t", "1", "depth", Path("model.onnx"), "", normalization=norm)
    (img,) = _images(1, 224, 384, seed=3)
    new, old = normalise(img, m), _old_normalise(img, norm)
    assert new.shape == old.shape == (3, 224, 384) and new.flags.c_contiguous
    assert np.array_equal(new.view(np.uint32), old.view(np.uint32))


def _video(tmp: Path, n: int) -> Frames:
    path = tmp / "video.mp4"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"mp4v"), 30.0, (160, 96))
    assert w.isOpened()
    for k in range(n):  # a moving gradient: every frame differs
        x = (np.arange(160)[None, :] + 7 * k) % 256
        img = np.repeat(np.broadcast_to(x, (96, 160))[..., None], 3, axis=2).astype(np.uint8)
        img[..., 1] = (3 * k) % 256
        w.write(img)
    w.release()
    return Frames(name="frames", file="frames.csv", t_ns=np.arange(n, dtype=np.int64),
                  line=np.arange(1, n + 1, dtype=np.int64), video="video.mp4",
                  frame_index=np.arange(n, dtype=np.int64), fs=DirFS(tmp, Limits()))


def _sequential(path: Path) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        out.append(img)
    cap.release()
    return out


def test_keyframes_read_with_grab_are_the_sequentially_read_frames(tmp_path: Path) -> None:
    frames = _video(tmp_path, 24)
    every = _sequential(tmp_path / "video.mp4")
    assert len(every) == 24
    which = [0, 1, 4, 9, 10, 23]
    got = list(iter_frames(frames, which))
    assert len(got) == len(which)
    for i, img in zip(which, got, strict=True):
        assert np.array_equal(img, every[i]), i
    assert not np.array_equal(got[2], every[3])  # the check can fail: frames differ


def test_a_frame_past_the_video_end_is_a_coded_error(tmp_path: Path) -> None:
    frames = _video(tmp_path, 6)
    frames.frame_index = np.array([0, 2, 3, 4, 5, 40], dtype=np.int64)
    with pytest.raises(BundleError) as err:
        list(iter_frames(frames, [1, 5]))
    assert err.value.code == "frames.video_frame_missing"


def test_onnxruntime_pool_does_not_spin() -> None:
    s = open_session(models_dir() / "hdmap-det-s" / "model.onnx", threads=2)
    opts = s.get_session_options()
    assert opts.get_session_config_entry("session.intra_op.allow_spinning") == "0"
    assert opts.intra_op_num_threads == 2
    spinning = open_session(models_dir() / "hdmap-det-s" / "model.onnx", threads=2, spin=True)
    assert spinning.get_session_options().get_session_config_entry(
        "session.intra_op.allow_spinning") == "1"
