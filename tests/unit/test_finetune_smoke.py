"""Hard-negative fine-tuning (issue 19): the bundled detector's weights rebuilt from its ONNX
file compute what onnxruntime computes; a few-step fine-tune from them with real negatives
and degraded frames runs, checkpoints, and exports a model our adapter loads."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from hdmap.lab.sim.session import SimOptions
from hdmap.lab.sim.world import WorldSpec
from hdmap.lab.sim.write import simulate
from hdmap.perception.detector import Detector, letterbox
from hdmap.perception.manifest import load_manifest

torch = pytest.importorskip("torch", reason="the train extra (torch): scripts/test.sh")
REPO = Path(__file__).resolve().parents[2]
SCRIPTS = REPO / "scripts"
BUNDLED = REPO / "models" / "hdmap-det-s" / "model.onnx"


def test_rebuilt_weights_equal_the_onnx_model() -> None:
    sys.path.insert(0, str(SCRIPTS))
    from training.from_onnx import max_difference, rebuild

    model = rebuild(BUNDLED, 12, (640, 384))
    img = cv2.imread(str(REPO / "tests" / "data" / "real_images" / "images" / "mt_dsc00001.jpg"))
    lb, _ = letterbox(img, 640, 384)
    x = np.ascontiguousarray(lb[..., ::-1].transpose(2, 0, 1)[None]).astype(np.float32) / 255
    # decoded output: box centres and sizes in input pixels (up to 640), scores 0-1
    assert max_difference(model, BUNDLED, x) < 1e-3
    # and a wrong network is refused, not silently half-loaded
    from training.nets import YoloS

    assert sum(p.numel() for p in model.parameters()) == sum(
        p.numel() for p in YoloS(12).parameters())
    with pytest.raises(ValueError, match="shape"):
        rebuild(BUNDLED, 5, (640, 384))


def test_finetune_with_real_negatives_runs_and_exports(tmp_path: Path) -> None:
    sim = tmp_path / "sim"
    simulate(sim, SimOptions(sessions=1, seed=2, fps=5.0, duration_s=4.0, train_every=2),
             WorldSpec(seed=2))
    ckpt = tmp_path / "ft.pt"
    r = subprocess.run([sys.executable, str(SCRIPTS / "train_detector.py"), "--data", str(sim),
                        "--out", str(ckpt), "--init-onnx", str(BUNDLED), "--negatives",
                        str(REPO / "tests" / "data" / "real_images"), "--negative-views", "2",
                        "--steps", "2", "--batch", "4", "--size", "256x160",
                        "--warm-fraction", "0", "--degrade", "1", "--save-every", "1",
                        "--threads", "1", "--distill", "1", "--distort", "1",
                        "--positive-share", "0.2", "--positive-views", "2"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "24 real negatives x 2 views" in r.stdout and "checkpoint" in r.stdout
    assert "distill" in r.stdout
    assert "6 real positives as 12 views" in r.stdout  # the set's boxed train photos
    c = torch.load(ckpt, map_location="cpu")
    assert c["steps"] == 2 and c["init_onnx"] == str(BUNDLED)
    bn = [v for k, v in c["state_dict"].items() if k.endswith("running_var")]
    assert bn and all(torch.allclose(v, torch.full_like(v, 1 - 1e-5)) for v in bn)  # frozen
    out = tmp_path / "models"
    r = subprocess.run([sys.executable, str(SCRIPTS / "export_onnx.py"), "--detector", str(ckpt),
                        "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    det = Detector(load_manifest(out / "hdmap-det-s" / "manifest.json"))
    assert (det.width, det.height) == (256, 160)
    assert len(det([np.zeros((360, 640, 3), np.uint8)])) == 1


def test_finetune_refuses_options_that_cannot_work(tmp_path: Path) -> None:
    sim = tmp_path / "sim"
    simulate(sim, SimOptions(sessions=1, seed=2, fps=5.0, duration_s=2.0, train_every=2),
             WorldSpec(seed=2))
    base = [sys.executable, str(SCRIPTS / "train_detector.py"), "--data", str(sim), "--out",
            str(tmp_path / "x.pt"), "--steps", "1", "--batch", "2", "--size", "128x96",
            "--warm-fraction", "0", "--threads", "1"]
    cases = [(["--no-distill", str(tmp_path)], "--no-distill: every directory must also be"),
             (["--positive-share", "0.2"], "--positive-share needs --negatives")]
    for extra, message in cases:
        r = subprocess.run(base + extra, capture_output=True, text=True, timeout=600)
        assert r.returncode != 0 and message in r.stderr, r.stderr[-1000:]
    assert not (tmp_path / "x.pt").exists()
