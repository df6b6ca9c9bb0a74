"""Where the accuracy benchmark loses a change: a perception that never reports cones or
barriers loses those added at detection; posts ranged 60 % too far are lost at ranging."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from hdmap.bundle.model import Session
from hdmap.lab.bench.accuracy import changes_found
from hdmap.lab.bench.stages import CachedPerception, lost_changes
from hdmap.lab.sim.oracle import OracleNoise, OraclePerception
from hdmap.lab.sim.session import SimOptions
from hdmap.lab.sim.truth import load_cameras, load_world, map_objects
from hdmap.lab.sim.world import WorldSpec
from hdmap.lab.sim.write import simulate
from hdmap.mapping.types import Params
from hdmap.pipeline.run import PipelineOptions, process_bundle
from hdmap.ports import Detections, FramePoses
from hdmap.store.memory import MemoryMapStore


class Spoilt:
    """The oracle, minus every cone and barrier, with posts ranged 60 % too far."""

    name = "spoilt"

    def __init__(self, oracle: OraclePerception) -> None:
        self.oracle, self.calls = oracle, 0

    def detect(self, session: Session, frames: NDArray[np.int64], *,
               poses: FramePoses | None = None,
               progress: Callable[[int, int], None] | None = None) -> Detections:
        self.calls += 1
        full = self.oracle.detect(session, frames)
        d = full.select((full.cls != "cone") & (full.cls != "barrier"))
        depth = np.where(d.cls == "post", d.depth_m * 1.6, d.depth_m)
        return Detections(d.frame, d.cls, d.confidence, d.box_xyxy, depth, d.meta)


def test_lost_changes_name_the_stage(tmp_path: Path) -> None:
    res = simulate(tmp_path, SimOptions(sessions=4, seed=0, fps=10.0, duration_s=60.0,
                                        render=False, train_every=0), WorldSpec(seed=0))
    world = load_world(tmp_path)
    oracle = OraclePerception(world, load_cameras(tmp_path), OracleNoise(), seed=0)
    spoilt = Spoilt(oracle)
    port = CachedPerception(spoilt)
    params = Params(adding_threshold=1)  # adds need two sessions: four short drives suffice
    store = MemoryMapStore(map_objects(tmp_path / "truth" / "hdmap_before.geojson"))
    done = []
    for s in sorted(res.sessions, key=lambda s: s.t0_ns):
        done.append(process_bundle(res.bundle(s), port, store, PipelineOptions(params=params)))
        process_bundle(res.bundle(s), port, store)  # a second call: cached, not perceived
    assert spoilt.calls == 4 and len(port.seen) == 4
    final = store.all_objects()
    found = changes_found(world, final, 2.0)
    lost = lost_changes(world, oracle, port.seen, [o for r in done for o in r.observations],
                        final, found, params)
    cls = {lm.object_id: lm.cls for lm in world.after}
    assert set(lost["add"]) == set(world.added) - found
    assert set(lost["delete"]) == set(world.removed) - found
    stages = {(cls[a], st) for a, st in lost["add"].items()}
    assert {("cone", "not detected"), ("barrier", "not detected")} & stages
    assert all(st in ("not detected", "not enough sessions")
               for a, st in lost["add"].items() if cls[a] in ("cone", "barrier"))
    assert ("post", "badly ranged") in stages
    assert not any(st == "not detected" for a, st in lost["add"].items() if cls[a] == "post")
