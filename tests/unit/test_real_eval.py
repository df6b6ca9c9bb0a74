"""False boxes on real negatives and AP on labelled real positives (issue 19), with a planted
detector (a constant ONNX graph: the same three boxes on every image) whose answers are known,
and the repository's real-image set read as the command reads it."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from hdmap.cli import app
from hdmap.mapping.types import CLASSES
from hdmap.perception.detector import Detector
from hdmap.perception.manifest import load_manifest, write_manifest
from hdmap.perception.real_eval import evaluate_real, load_set
from tests.unit.test_perception import NAMES, _constant_model, _v5

REPO = Path(__file__).resolve().parents[2]
# the planted boxes at confidence 0.3 in a 192 x 128 image: post 0.72 (30, 30, 50, 50),
# hydrant 0.63 (32, 30, 52, 50), cone 0.45 (134, 48, 146, 72)


def _detector(tmp: Path, conf: float = 0.3) -> Detector:
    d = tmp / "det"
    d.mkdir(exist_ok=True)
    model = _constant_model(_v5(), d / "model.onnx", [1, 3, 64, 96])
    write_manifest(d / "manifest.json", model, name="planted", version="1", task="detect",
                   class_names=NAMES, licence="test")
    return Detector(load_manifest(d / "manifest.json"), conf=conf)


def _set(tmp: Path) -> Path:
    root = tmp / "real"
    (root / "images").mkdir(parents=True)
    (root / "labels").mkdir()
    rows = [("a", "eval", "post", "no"), ("b", "eval", "", "no"), ("c", "eval", "", "no"),
            ("d", "train", "", "no"), ("e", "eval", "hydrant", "yes")]
    for name, *_ in rows:
        cv2.imwrite(str(root / "images" / f"{name}.jpg"), np.zeros((128, 192, 3), np.uint8))
    # e: the hydrant exactly where the planted box is (YOLO: cx, cy, w, h normalised)
    h = CLASSES.index("hydrant")
    (root / "labels" / "e.txt").write_text(f"{h} {42 / 192} {40 / 128} {20 / 192} {20 / 128}\n")
    with (root / "index.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["file", "split", "present", "labelled"])
        w.writerows([(f"images/{n}.jpg", s, p, lab) for n, s, p, lab in rows])
    return root


def test_false_boxes_are_the_absent_classes_per_negative(tmp_path: Path) -> None:
    res = evaluate_real(_detector(tmp_path), _set(tmp_path),
                        ap_det=_detector(tmp_path, conf=0.001))
    ev = res["eval"]
    # negatives b and c: 3 boxes each; a (post present): 2; e (hydrant present): 2
    assert (ev["images"], ev["negatives"]) == (4, 2)
    assert ev["false_per_negative"] == 3.0 and ev["false_max_negative"] == 3
    assert ev["false_by_class_negatives"] == {"post": 2, "hydrant": 2, "cone": 2}
    assert ev["false_absent_per_image"] == (2 + 3 + 3 + 2) / 4
    assert ev["false_absent_by_image"] == {"a": 2, "b": 3, "c": 3, "e": 2}
    # the planted hydrant box is the labelled one: AP 1 at every IoU; re-indexed by name
    # (the planted model's hydrant is its class 2, ours is 6)
    assert ev["positives_labelled"] == 1 and ev["ap"] == {"ap_50_95": 1.0, "ap_50": 1.0}
    # per class: the one labelled hydrant found at the serving confidence
    assert ev["per_class"] == {"hydrant": {"boxes": 1, "recall": 1.0, "ap_50": 1.0}}
    # a serving detector above every planted score finds nothing: recall 0, AP kept
    high = evaluate_real(_detector(tmp_path, conf=0.9), tmp_path / "real",
                         ap_det=_detector(tmp_path, conf=0.001))
    assert high["eval"]["per_class"]["hydrant"] == {"boxes": 1, "recall": 0.0, "ap_50": 1.0}
    assert res["train"]["negatives"] == 1 and res["train"]["false_per_negative"] == 3.0


def test_a_plain_folder_is_negatives_and_unknown_classes_are_refused(tmp_path: Path) -> None:
    root = _set(tmp_path)
    plain = load_set(root / "images")
    assert len(plain) == 5 and all(not im.present and im.split == "eval" for im in plain)
    (root / "index.csv").write_text("file,split,present,labelled\nimages/a.jpg,eval,stop_sign,no\n")
    with pytest.raises(ValueError, match="stop_sign"):
        load_set(root)


def test_repository_set_is_complete_and_licensed() -> None:
    root = REPO / "tests" / "data" / "real_images"
    images = load_set(root)
    assert len(images) >= 15 and all(im.path.exists() for im in images)
    assert {im.split for im in images} == {"train", "eval"}
    licences = (root / "LICENSES").read_text()
    with (root / "index.csv").open() as f:
        for row in csv.DictReader(f):
            assert len(row["commit"]) == 40 and row["repo"] in licences and row["licence"]
            img = cv2.imread(str(root / row["file"]))
            assert img is not None and img.shape[1] == 640
            if row["labelled"] == "yes" and row["present"]:
                # boxed by hand: every box inside the photo, of a class said to be present
                rows = np.loadtxt(root / "labels" / f"{Path(row['file']).stem}.txt", ndmin=2)
                assert len(rows), row["file"]
                assert {CLASSES[int(k)] for k in rows[:, 0]} <= set(row["present"].split())
                lo, hi = rows[:, 1:3] - rows[:, 3:5] / 2, rows[:, 1:3] + rows[:, 3:5] / 2
                assert (lo > -1e-3).all() and (hi < 1 + 1e-3).all(), row["file"]
    assert sum(p.stat().st_size for p in (root / "images").iterdir()) < 5e6


def test_eval_models_reports_real_negatives(tmp_path: Path) -> None:
    from hdmap.lab.sim.session import SimOptions
    from hdmap.lab.sim.world import WorldSpec
    from hdmap.lab.sim.write import simulate

    sim = tmp_path / "sim"
    simulate(sim, SimOptions(sessions=1, seed=3, fps=5.0, duration_s=2.0, train_every=5),
             WorldSpec(seed=3))
    models = tmp_path / "models"
    models.mkdir()
    (models / "hdmap-det-s").symlink_to(REPO / "models" / "hdmap-det-s")
    r = CliRunner().invoke(app, ["eval", "models", "--models", str(models), "--data", str(sim),
                                 "--real", str(_set(tmp_path)), "--json"])
    assert r.exit_code == 0, r.output
    real = json.loads(r.stdout)["real"]
    assert len(real) == 1 and real[0]["conf"] == 0.3 and real[0]["eval"]["negatives"] == 2
