"""``hdmap bench accuracy --work DIR``: the simulated drives are made once and reused by a
run with the same options (the same figures, no file written again); other options make
them again."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hdmap.lab.bench.accuracy import AccuracyOptions, run
from hdmap.ports import FULLY_DETECTED, Detections


def _mtimes(d: Path) -> dict[str, int]:
    return {str(p.relative_to(d)): p.stat().st_mtime_ns for p in sorted(d.rglob("*"))
            if p.is_file()}


def test_the_work_directory_is_reused_when_the_options_match(tmp_path: Path) -> None:
    opts = AccuracyOptions(ks=(2,), seed=3, duration_s=12.0, fps=5.0, rules=("visible",))
    first = run(opts, tmp_path)
    before = _mtimes(tmp_path / "bundles")
    again = run(opts, tmp_path)
    assert again["rows"] == first["rows"]
    assert _mtimes(tmp_path / "bundles") == before  # nothing simulated again
    other = run(AccuracyOptions(ks=(2,), seed=4, duration_s=12.0, fps=5.0,
                                rules=("visible",)), tmp_path)
    assert other["setup"]["seed"] == 4
    assert _mtimes(tmp_path / "bundles") != before  # another world: made again


def test_false_adds_are_explained_for_every_rule(tmp_path: Path) -> None:
    out = run(AccuracyOptions(ks=(3,), seed=3, duration_s=12.0, fps=5.0,
                              rules=("visible", "evidence")), tmp_path)
    assert set(out["false_adds"]) == {"visible", "evidence"}
    for rows in out["false_adds"].values():
        for r in rows:
            assert {"cls", "support", "nearest_same_class_m", "nearest_any_m"} <= set(r)


def test_detections_kept_on_disk_are_reused(tmp_path: Path) -> None:
    import numpy as np

    from hdmap.bundle.open import load_session
    from hdmap.lab.bench.stages import CachedPerception
    from hdmap.lab.sim.oracle import OraclePerception
    from hdmap.lab.sim.session import SimOptions
    from hdmap.lab.sim.truth import load_cameras, load_world
    from hdmap.lab.sim.world import WorldSpec
    from hdmap.lab.sim.write import simulate

    res = simulate(tmp_path / "sim", SimOptions(sessions=1, seed=3, fps=5.0, duration_s=8.0,
                                                render=False, train_every=0), WorldSpec(seed=3))
    oracle = OraclePerception(load_world(tmp_path / "sim"), load_cameras(tmp_path / "sim"))
    session = load_session(res.bundle(res.sessions[0]))
    frames = np.arange(0, 40, 2, dtype=np.int64)
    first = CachedPerception(oracle, disk=tmp_path / "perceived", key="k1").detect(
        session, frames)
    again = CachedPerception(oracle, disk=tmp_path / "perceived", key="k1").detect(
        session, frames)
    assert again.meta.get("cached") is True and "cached" not in first.meta
    np.testing.assert_array_equal(again.box_xyxy, first.box_xyxy)
    np.testing.assert_array_equal(again.cls, first.cls)
    other = CachedPerception(oracle, disk=tmp_path / "perceived", key="k2").detect(
        session, frames)
    assert "cached" not in other.meta  # another key: computed again
    fewer = CachedPerception(oracle, disk=tmp_path / "perceived", key="k1").detect(
        session, frames[:5])
    assert "cached" not in fewer.meta  # other keyframes: computed again

    class Strided:  # a perception whose strided detector ran on every 3rd keyframe only
        name = "strided"

        def detect(self, session: Any, frames: Any, **kw: Any) -> Detections:
            d = oracle.detect(session, frames)
            return Detections(d.frame, d.cls, d.confidence, d.box_xyxy, d.depth_m,
                              {FULLY_DETECTED: [int(f) for f in frames[::3]]})

    for n in range(2):  # computed, then read back from the disk: the evidence frames kept
        got = CachedPerception(Strided(), disk=tmp_path / "perceived", key="k3").detect(
            session, frames)
        assert got.meta.get("cached", False) is bool(n)
        assert got.meta[FULLY_DETECTED] == [int(f) for f in frames[::3]]


def test_false_deletes_are_the_deleted_objects_that_still_stand() -> None:
    from hdmap.lab.bench.accuracy import false_delete_ids
    from hdmap.lab.sim.world import WorldSpec, build_world
    from hdmap.mapping.types import MapObject

    world = build_world(WorldSpec(seed=1, n_removed=2))
    gone = set(world.removed)
    standing = [lm for lm in world.before if lm.object_id not in gone]
    objs = [MapObject(lm.object_id, lm.cls, (0.0, 0.0, 0.0)) for lm in world.before]
    deleted = {world.removed[0], standing[0].object_id, standing[3].object_id}
    objs = [MapObject(o.object_id, o.cls, o.llh, status="deleted",
                      seen_by=frozenset({"s1"})) if o.object_id in deleted else o for o in objs]
    got = false_delete_ids(world, objs)
    assert [g["object_id"] for g in got] == [standing[0].object_id, standing[3].object_id]
    assert got[0]["cls"] == standing[0].cls and got[0]["seen_by"] == 1
