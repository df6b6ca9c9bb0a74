"""The evidence's storage budget (hdmap.pipeline.evidence_budget): what goes first, what
stays."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from hdmap.pipeline.evidence import EvidenceSet, encode_jpeg
from hdmap.pipeline.evidence_budget import (
    MIN_LONG_PX,
    PERCEPTION_SHARE,
    QUALITY_STEPS,
    SCALE_STEPS,
    bundle_bytes,
    fit_budget,
    total_bytes,
)


def noisy(seed: int, size: tuple[int, int] = (144, 256)) -> np.ndarray:
    """A photo-like image (smooth gradients plus noise) that JPEG cannot squeeze to nothing."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:size[0], 0:size[1]]
    base = np.stack([(x + seed) % 256, (y * 2) % 256, (x + y) % 256], axis=-1)
    return np.clip(base + rng.normal(0, 40, base.shape), 0, 255).astype(np.uint8)


def evidence(n_views: int = 20, shown: tuple[int, ...] = (3, 11)) -> EvidenceSet:
    ev = EvidenceSet("s1")
    for k in range(n_views):
        name = f"view-{5 * k}"
        ev.images[name] = encode_jpeg(noisy(k), 60)
        ev.sizes[name] = (256, 144)
        ev.views.append({"name": name, "key": 5 * k, "frame": 5 * k, "t_ns": k, "scale": 0.4})
    for j, k in enumerate(shown):
        ev.images[f"crop-{j}"] = encode_jpeg(noisy(100 + j, (64, 64)), 60)
        ev.observations.append({"obs_id": f"o{j}", "crop": f"crop-{j}",
                                "keyframe": f"view-{5 * k}"})
    return ev


def test_within_budget_nothing_changes() -> None:
    ev = evidence()
    before = dict(ev.images)
    fit_budget(ev, 10 * total_bytes(ev))
    assert ev.images == before
    assert ev.budget["views_dropped"] == 0 and ev.budget["quality"] is None
    assert not ev.budget["over"]


def test_no_budget_means_no_cap() -> None:
    ev = evidence()
    before = dict(ev.images)
    fit_budget(ev, 0)
    assert ev.images == before and not ev.budget["over"]


def test_spare_views_go_first_and_shown_ones_stay() -> None:
    ev = evidence()
    full = total_bytes(ev)
    session_budget = int(0.7 * full / PERCEPTION_SHARE)  # about a third of the views must go
    fit_budget(ev, session_budget)
    names = [v["name"] for v in ev.views]
    assert "view-15" in names and "view-55" in names  # the observations' keyframes stay
    assert names[0] == "view-0"  # the first spare view stays
    assert ev.budget["views_dropped"] > 0 and ev.budget["quality"] is None  # no re-encoding
    assert total_bytes(ev) <= PERCEPTION_SHARE * session_budget
    assert set(ev.images) == {*names, "crop-0", "crop-1"}  # images and views agree
    assert ev.budget["bytes_before"] == full and ev.budget["bytes"] == total_bytes(ev)


def test_then_quality_is_lowered_and_an_impossible_budget_is_said() -> None:
    ev = evidence(n_views=4, shown=(0, 1, 2, 3))  # every view shown: none may be dropped
    full = total_bytes(ev)
    fit_budget(ev, int(0.8 * full / PERCEPTION_SHARE))
    assert ev.budget["views_dropped"] == 0
    assert ev.budget["quality"] in QUALITY_STEPS
    assert total_bytes(ev) < full
    for data in ev.images.values():  # still JPEGs
        assert cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) is not None
    tiny = evidence(n_views=4, shown=(0, 1, 2, 3))
    fit_budget(tiny, 100)
    assert tiny.budget["over"] and tiny.budget["quality"] == QUALITY_STEPS[-1]
    assert len(tiny.views) == 4


def test_last_the_images_shrink_and_the_boxes_follow() -> None:
    ev = evidence(n_views=4, shown=(0, 1, 2, 3))
    ev.observations[1]["box"] = [100, 40, 141, 81]  # on view-5, in its 256 px pixels
    fit_budget(ev, 100)  # impossible: every step is taken
    assert ev.budget["shrunk"] == SCALE_STEPS[-1] and ev.budget["over"]
    w, h = ev.sizes["view-5"]
    img = cv2.imdecode(np.frombuffer(ev.images["view-5"], np.uint8), cv2.IMREAD_COLOR)
    assert (img.shape[1], img.shape[0]) == (w, h) == (128, 72)
    assert ev.views[1]["scale"] == 0.4 * 0.5
    assert ev.observations[1]["box"] == [50, 20, 71, 41]
    assert ev.sizes["crop-0"] == (64, 64)  # never below MIN_LONG_PX (96): a 64 px crop stays
    assert MIN_LONG_PX > 64


def test_bundle_bytes_of_a_zip_and_of_a_directory(tmp_path: Path) -> None:
    d = tmp_path / "b"
    d.mkdir()
    (d / "a.bin").write_bytes(b"x" * 100)
    (d / "sub").mkdir()
    (d / "sub" / "c.bin").write_bytes(b"y" * 23)
    z = tmp_path / "b.zip"
    z.write_bytes(b"z" * 77)
    assert bundle_bytes(d) == 123 and bundle_bytes(z) == 77
    assert bundle_bytes(tmp_path / "missing") == 0
