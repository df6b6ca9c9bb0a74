"""The pipeline function end to end on simulated drives (oracle perception, memory store)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hdmap.errors import BundleError
from hdmap.geo.geodesy import enu_from_geodetic
from hdmap.lab.bench.accuracy import AccuracyOptions, run
from hdmap.lab.sim.drive import AttitudeModel, GnssModel
from hdmap.lab.sim.oracle import OracleNoise, OraclePerception
from hdmap.lab.sim.session import SimOptions
from hdmap.lab.sim.truth import load_cameras, load_world, map_objects
from hdmap.lab.sim.world import WorldSpec
from hdmap.lab.sim.write import simulate
from hdmap.mapping.types import MapObject
from hdmap.pipeline.run import PipelineOptions, process_bundle, select_keyframes, view_track
from hdmap.ports import Detections, FramePoses
from hdmap.store.memory import MemoryMapStore

EXACT = SimOptions(sessions=1, seed=5, fps=10.0, duration_s=25.0, render=False,
                   gnss=GnssModel(0.0, 0.0, 45.0, 0.0, 0.0, 0.0),
                   attitude=AttitudeModel(0.0, 60.0, 0.0, 0.0))


def test_noise_free_drive_locates_every_observation(tmp_path: Path) -> None:
    res = simulate(tmp_path / "s", EXACT, WorldSpec(seed=5))
    world = load_world(res.out)
    oracle = OraclePerception(world, load_cameras(res.out), OracleNoise.none())
    store = MemoryMapStore(map_objects(res.out / "truth" / "hdmap_before.geojson"))
    r = process_bundle(res.bundle(res.sessions[0]), oracle, store, PipelineOptions(align=False))
    assert r.applied and r.counts["observations"] > 10
    origin = np.array(world.origin_llh)
    static = [o for o in r.observations if o.cls != "dynamic_obstacle"]
    enu = enu_from_geodetic(np.array([o.llh for o in static]), origin)[:, :2]
    err = []
    for o, p in zip(static, enu, strict=True):
        pts = np.array([lm.box.centre[:2] for lm in world.after if lm.cls == o.cls])
        err.append(np.linalg.norm(pts - p, axis=1).min())
    assert np.median(err) < 0.3 and np.percentile(err, 90) < 1.0
    # nothing changed where this short drive looked, so nothing is added or deleted
    assert r.adds == [] and r.deletes == []
    # applying the same session again changes nothing
    again = process_bundle(res.bundle(res.sessions[0]), oracle, store, PipelineOptions())
    assert not again.applied


def test_bad_bundle_is_a_bundle_error_and_changes_nothing(tmp_path: Path) -> None:
    res = simulate(tmp_path / "s", SimOptions(sessions=1, fps=5.0, duration_s=4.0,
                                              render=False), WorldSpec())
    b = res.bundle(res.sessions[0])
    (b / "gnss.csv").write_text("t_ns,lat_deg\n1,2\n")
    store = MemoryMapStore([MapObject("o", "post", (51.0, -114.0, 1000.0))])
    oracle = OraclePerception(res.world, {s.session_id: s.camera for s in res.sessions})
    with pytest.raises(BundleError):
        process_bundle(b, oracle, store)
    assert store.applied_sessions() == [] and len(store.all_objects()) == 1


def test_keyframes_skip_a_stopped_car() -> None:
    t = np.arange(100, dtype=np.int64) * 33_333_333
    pos = np.zeros((100, 3))
    pos[50:, 0] = np.arange(50) * 0.5  # stopped for 50 frames, then 15 m/s
    keys = select_keyframes(t, pos, np.ones(100, bool), every_s=0.1, every_m=1.0)
    assert keys[0] == 0 and not ((keys > 0) & (keys < 50)).any()
    assert np.all(np.diff(t[keys[1:]]) >= 100_000_000 - 1)


def test_accuracy_benchmark_rows() -> None:
    out = run(AccuracyOptions(ks=(1, 2), duration_s=20.0, fps=10.0))
    keys = {"k", "delete_rule", "add_precision", "add_recall", "delete_precision",
            "delete_recall", "keep_accuracy", "add_pos_err_median_m", "add_pos_err_p95_m"}
    assert len(out["rows"]) == 4
    for row in out["rows"]:
        assert keys <= set(row) and row["delete_rule"] in ("visible", "region")
        assert row["keep_accuracy"] is not None and 0.0 <= row["keep_accuracy"] <= 1.0


def test_a_session_without_an_accurate_frame_says_so(tmp_path: Path) -> None:
    """Every frame dropped by the accuracy limit: processed (nothing to map), with the
    ``frames.none_accurate_enough`` warning and the dropped frames counted; with the default
    limit the same drive has keyframes and no such warning."""
    res = simulate(tmp_path / "s", SimOptions(sessions=1, seed=2, fps=5.0, duration_s=6.0,
                                              render=False), WorldSpec(seed=2))
    oracle = OraclePerception(res.world, {s.session_id: s.camera for s in res.sessions})
    bundle = res.bundle(res.sessions[0])
    ok = process_bundle(bundle, oracle, MemoryMapStore([]), PipelineOptions())
    assert ok.counts["keyframes"] > 0 and ok.counts["inaccurate_frames"] == 0
    assert not [w for w in ok.warnings if w.code.startswith("frames.")]
    r = process_bundle(bundle, oracle, MemoryMapStore([]), PipelineOptions(max_h_acc_m=0.001))
    assert r.counts["keyframes"] == 0 and r.adds == [] and r.deletes == []
    assert r.counts["inaccurate_frames"] == r.counts["frames"] > 0
    (w,) = [w for w in r.warnings if w.code == "frames.none_accurate_enough"]
    assert w.severity == "warning" and w.file == "gnss.csv"
    assert f"all {r.counts['frames']} placed frames" in w.message and "0.001 m" in w.message
    assert w.hint is not None and "HDMAP_MAX_H_ACC_M" in w.hint
    assert r.counts["warnings"] == len(r.warnings)


def test_warnings_payload_keeps_the_first_and_counts_all() -> None:
    from hdmap.errors import WARNINGS_CAP, Problem, warnings_payload

    ws = [Problem("gnss.gap", f"gap {i}", file="gnss.csv", hint="keep GNSS on",
                  severity="warning") for i in range(WARNINGS_CAP + 7)]
    doc = warnings_payload(ws)
    assert doc["warnings_total"] == WARNINGS_CAP + 7 and len(doc["warnings"]) == WARNINGS_CAP
    assert doc["warnings"][0] == {"code": "gnss.gap", "message": "gap 0", "file": "gnss.csv",
                                  "hint": "keep GNSS on", "severity": "warning"}
    assert warnings_payload([]) == {"warnings": [], "warnings_total": 0}


def test_a_marking_on_the_road_hides_nothing() -> None:
    """The view track's occluders are the session's detections but the flat ones: a solid
    marking across the lower image (a stop line 14 m ahead) cannot hide a post behind it,
    a parked car can (with the height margin, docs/algorithm.md, "Occlusion")."""
    n = 3
    poses = FramePoses(np.arange(n, dtype=np.int64), np.zeros((n, 3)),
                       np.repeat(np.eye(3)[None], n, 0), np.ones(n, bool),
                       np.array([""] * n), 0.0)
    det = Detections(np.array([0, 1, 2, 2]), np.array(
        ["pavement_marking_white_solid", "manhole", "dynamic_obstacle", "post"]),
        np.full(4, 0.9), np.array([[385.0, 184, 596, 198], [300, 200, 340, 210],
                                   [10, 140, 90, 170], [500, 100, 505, 160]]),
        np.array([14.3, 9.0, 12.0, 20.0]))
    K = np.array([[500.0, 0, 320], [0, 500.0, 180], [0, 0, 1]])
    views = view_track(poses, np.arange(n, dtype=np.int64), K, 640, 360, det, 40.0)
    assert views is not None
    assert views.occ_frame.tolist() == [2, 2]
    np.testing.assert_allclose(views.occ_depth_m, [12.0, 20.0])
