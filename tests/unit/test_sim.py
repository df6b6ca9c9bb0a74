"""The simulator: valid bundles, loadable truth, determinism, exact depth, oracle agreement."""

from __future__ import annotations

import dataclasses
import filecmp
import json
from pathlib import Path

import numpy as np
import pytest

from hdmap.bundle.validate import validate
from hdmap.lab.sim.oracle import OracleNoise, OraclePerception
from hdmap.lab.sim.raycast import pixel_rays, ray_box_t
from hdmap.lab.sim.render import Look, Renderer
from hdmap.lab.sim.session import SimOptions
from hdmap.lab.sim.truth import load_cameras, load_world, map_objects
from hdmap.lab.sim.world import Box, WorldSpec, build_world, intersects
from hdmap.lab.sim.write import SimResult, simulate
from hdmap.mapping.types import CLASSES, FLAT_CLASSES

SMALL = SimOptions(sessions=2, seed=3, fps=10.0, duration_s=6.0, train_every=20)


@pytest.fixture(scope="module")
def small_sim(tmp_path_factory: pytest.TempPathFactory) -> SimResult:
    return simulate(tmp_path_factory.mktemp("sim") / "a", SMALL, WorldSpec(seed=3))


def test_world_has_every_class_and_the_changes() -> None:
    w = build_world(WorldSpec(seed=1, n_added=9, n_removed=7))
    assert {lm.cls for lm in w.after} == set(CLASSES)
    before = {lm.object_id for lm in w.before}
    after = {lm.object_id for lm in w.after}
    assert len(w.added) == 9 and len(w.removed) == 7
    assert set(w.removed) <= before and not set(w.removed) & after
    assert set(w.added) <= after and not set(w.added) & before
    assert not any(lm.cls == "dynamic_obstacle" for lm in w.before)


@pytest.mark.parametrize("seed", [0, 2, 3, 11, 23, 97])
def test_no_two_solids_share_space(seed: int) -> None:
    # seed 0 used to put cone-002 inside a parked car and seed 97 barrier-002 and hydrant-024:
    # never visible, so "faced and missed" by every pass, and falsely deleted
    w = build_world(WorldSpec(seed=seed))
    every = {lm.object_id: lm for lm in [*w.before, *w.after]}.values()
    solid = [lm for lm in every if lm.cls not in FLAT_CLASSES]
    clash = [(a.object_id, b.object_id) for i, a in enumerate(solid) for b in solid[i + 1:]
             if intersects(a.box, b.box)]
    assert clash == []


def test_intersects_is_a_box_overlap_test() -> None:
    car = Box((0.0, 0.0, 0.75), (2.2, 0.9, 0.75), (1.0, 0.0, 0.0))
    assert intersects(car, Box((1.3, 0.4, 0.36), (0.16, 0.16, 0.36), (1.0, 0.5, 0.0)))
    beside = Box((0.0, 1.2, 0.36), (0.16, 0.16, 0.36), (1.0, 0.5, 0.0))  # 0.14 m clear
    assert not intersects(car, beside)
    assert intersects(car, beside, clearance_m=0.2)
    assert not intersects(car, Box((0.0, 0.0, 5.1), (0.2, 0.2, 0.5), (0.0, 0.0, 0.0)))


def test_bundles_validate(small_sim: SimResult) -> None:
    for s in small_sim.sessions:
        report, session = validate(small_sim.bundle(s))
        assert report.ok, [str(p) for p in report.problems]
        assert session is not None and session.frames is not None
        assert len(session.frames) == len(s.frames_t_ns)
        assert [p.code for p in report.problems if p.severity == "warning"] == []


def test_truth_files_load(small_sim: SimResult) -> None:
    out = small_sim.out
    world = load_world(out)
    before = map_objects(out / "truth" / "hdmap_before.geojson")
    assert {o.object_id for o in before} == {lm.object_id for lm in world.before}
    changes = json.loads((out / "truth" / "changes.json").read_text())
    assert sorted(changes["removed"]) == sorted(world.removed)
    assert len(changes["unchanged"]) + len(changes["removed"]) == len(before)
    cams = load_cameras(out)
    assert set(cams) == {s.session_id for s in small_sim.sessions}
    labels = sorted((out / "train" / "labels").glob("*.txt"))
    assert labels and (out / "train" / "depth").is_dir()
    rows = [line.split() for p in labels for line in p.read_text().splitlines()]
    assert rows and all(0 <= int(r[0]) < len(CLASSES) and len(r) == 5 for r in rows)


def test_same_seed_same_bytes(small_sim: SimResult, tmp_path: Path) -> None:
    again = simulate(tmp_path / "b", SMALL, WorldSpec(seed=3))
    cmp = filecmp.dircmp(small_sim.out, again.out)
    _assert_same(cmp)


def _assert_same(cmp: filecmp.dircmp[str]) -> None:
    assert not cmp.left_only and not cmp.right_only
    _, mismatch, errors = filecmp.cmpfiles(cmp.left, cmp.right, cmp.common_files, shallow=False)
    assert not mismatch and not errors, (cmp.left, mismatch)
    for sub in cmp.subdirs.values():
        _assert_same(sub)


def test_rendered_depth_is_camera_z_of_true_surface(small_sim: SimResult) -> None:
    world = small_sim.world
    s = small_sim.sessions[0]
    cam = s.camera
    r = Renderer(world, cam.K, cam.width, cam.height, Look())
    checked = 0
    for f in range(0, len(cam.t_ns), 2):
        frame = r.render(cam.enu[f], cam.enu_from_camera[f])
        for idx in np.unique(frame.object_index[frame.object_index >= 0])[:6]:
            vs, us = np.nonzero(frame.object_index == idx)
            uv = np.column_stack([us, vs]).astype(np.float64)
            box = world.after[int(idx)].box
            lo = np.array(box.centre) - box.half
            hi = np.array(box.centre) + box.half
            t = ray_box_t(cam.enu[f], pixel_rays(uv, cam.K, cam.enu_from_camera[f]),
                          lo[None], hi[None])[:, 0]
            got = frame.depth_m[vs, us]
            assert np.isfinite(t).all()
            np.testing.assert_allclose(got, t, rtol=2e-4, atol=2e-4)
            checked += len(us)
    assert checked > 1000


def test_oracle_boxes_agree_with_renderer(small_sim: SimResult) -> None:
    world = small_sim.world
    s = small_sim.sessions[1]
    cam = s.camera
    oracle = OraclePerception(world, {s.session_id: cam}, OracleNoise.none())
    r = Renderer(world, cam.K, cam.width, cam.height)
    agree = total = 0
    for f in range(0, len(cam.t_ns), 5):
        frame = r.render(cam.enu[f], cam.enu_from_camera[f])
        for tb in oracle.truth_boxes(cam, f):
            u = round((tb.box_xyxy[0] + tb.box_xyxy[2]) / 2)
            v = round((tb.box_xyxy[1] + tb.box_xyxy[3]) / 2)
            total += 1
            if frame.object_index[v, u] == tb.index:
                agree += 1
                assert frame.depth_m[v, u] == pytest.approx(tb.depth_m, rel=0.03, abs=0.05)
    assert total > 10 and agree / total > 0.8


def test_no_render_writes_placeholder_video_and_truth_boxes(tmp_path: Path) -> None:
    res = simulate(tmp_path / "n", SimOptions(sessions=1, seed=1, fps=5.0, duration_s=4.0,
                                              render=False), WorldSpec(seed=1))
    s = res.sessions[0]
    assert (res.bundle(s) / "video.mp4").exists() and not (tmp_path / "n" / "train").exists()
    boxes = (tmp_path / "n" / "truth" / "sessions" / f"{s.session_id}_boxes.csv").read_text()
    assert boxes.startswith("frame,object_id,class,u0,v0,u1,v1,visible,depth_m")
    report, _ = validate(res.bundle(s))
    assert report.ok


def _frame_times(bundle: Path) -> np.ndarray:
    rows = (bundle / "frames.csv").read_text().splitlines()
    col = rows[0].split(",").index("t_ns")
    return np.array([int(r.split(",")[col]) for r in rows[1:]], np.int64)


def test_harder_scenarios_change_only_what_they_say(tmp_path: Path) -> None:
    """A camera clock offset shifts every 4th session's frame stamps (the truth camera keeps
    the true times); a crooked mount turns every 4th phone; a forced look applies to all;
    the other sessions are byte-identical to the default run."""
    base = SimOptions(sessions=4, seed=5, fps=5.0, duration_s=3.0, render=False, train_every=0)
    default = simulate(tmp_path / "d", base, WorldSpec(seed=5))
    odd = simulate(tmp_path / "o", dataclasses.replace(
        base, clock_offset_every=4, crooked_every=4, look=("night", "rain")), WorldSpec(seed=5))
    for a, b in zip(default.sessions, odd.sessions, strict=True):
        assert a.session_id == b.session_id and b.look == Look("night", "rain")
        t_default, t_odd = _frame_times(default.bundle(a)), _frame_times(odd.bundle(b))
        if b.index == 3:  # the 4th session
            assert 200e6 <= abs(b.clock_offset_ns) <= 400e6
            assert np.all(t_odd - t_default == b.clock_offset_ns)
            np.testing.assert_array_equal(b.frames_t_ns, a.frames_t_ns)  # rendered on time
            assert 6 <= abs(b.phone.yaw_deg - a.phone.yaw_deg) <= 12
            assert 6 <= abs(b.phone.roll_deg - a.phone.roll_deg) <= 12
            # the oracle finds the true frame behind each wrongly stamped one
            from hdmap.bundle.open import load_session

            frames = np.arange(len(t_odd))
            oracle = OraclePerception(load_world(tmp_path / "o"), load_cameras(tmp_path / "o"),
                                      OracleNoise(), seed=1)
            got = oracle.detect(load_session(odd.bundle(b)), frames)
            assert len(got.cls) > 0
        else:
            assert b.clock_offset_ns == 0 and b.phone == a.phone
            np.testing.assert_array_equal(t_odd, t_default)
            for name in ("gnss.csv", "frames.csv"):
                assert filecmp.cmp(default.bundle(a) / name, odd.bundle(b) / name,
                                   shallow=False)


def test_accuracy_benchmark_refuses_an_unknown_scenario() -> None:
    from hdmap.lab.bench.accuracy import AccuracyOptions, run

    with pytest.raises(ValueError, match="unknown scenario 'fog'"):
        run(AccuracyOptions(ks=(1,), duration_s=5.0, scenario="fog"))
