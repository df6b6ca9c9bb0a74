"""A few-step run of each training script, the export to ONNX with manifests, and the
evaluation on a tiny rendered held-out split; the exported models load in our adapters."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hdmap.lab.sim.session import SimOptions
from hdmap.lab.sim.world import WorldSpec
from hdmap.lab.sim.write import simulate
from hdmap.perception.depth import DepthModel
from hdmap.perception.detector import Detector
from hdmap.perception.manifest import load_manifest

pytest.importorskip("torch", reason="the train extra (torch) is installed by scripts/test.sh")
SCRIPTS = Path(__file__).resolve().parents[2] / "scripts"


def _run(*args: str) -> str:
    r = subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout


def test_train_export_evaluate(tmp_path: Path) -> None:
    sim = tmp_path / "sim"
    simulate(sim, SimOptions(sessions=1, seed=2, fps=5.0, duration_s=4.0, train_every=2),
             WorldSpec(seed=2))
    log = _run(str(SCRIPTS / "train_detector.py"), "--data", str(sim), "--out",
               str(tmp_path / "det.pt"), "--steps", "2", "--batch", "4", "--size", "256x160",
               "--warm-size", "192x128", "--warm-fraction", "0.5")
    assert "step 1/2 192x128" in log and "step 2/2 256x160" in log  # progressive resizing
    _run(str(SCRIPTS / "train_depth.py"), "--data", str(sim), "--out",
         str(tmp_path / "depth.pt"), "--steps", "2", "--batch", "4", "--size", "160x96")
    out = tmp_path / "models"
    _run(str(SCRIPTS / "export_onnx.py"), "--detector", str(tmp_path / "det.pt"), "--depth",
         str(tmp_path / "depth.pt"), "--out", str(out), "--detector-recipe", "train it")
    assert json.loads((out / "hdmap-det-s" / "manifest.json").read_text())["training"][
        "recipe"] == ["train it"]
    det = Detector(load_manifest(out / "hdmap-det-s" / "manifest.json"))
    assert (det.width, det.height) == (256, 160) and len(det.names) == 12
    img = np.zeros((360, 640, 3), np.uint8)
    assert len(det([img, img])) == 2
    depth = DepthModel(load_manifest(out / "hdmap-depth-s" / "manifest.json"))
    assert depth(img).shape == (360, 640)
    res = json.loads(_run("-m", "hdmap", "eval", "models", "--models", str(out), "--data",
                          str(sim), "--json"))
    assert {"ap_50_95", "ap_50", "latency_ms_median"} <= set(res["detector"])
    assert {"absrel", "rmse_m", "latency_ms_median"} <= set(res["depth"])
    assert res["ranging"]["ground_plane_absrel_median"] is not None
