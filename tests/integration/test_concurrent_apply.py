"""Many mapping workers on one PostGIS map (issue 29 item 2): three worker processes apply
the sessions of one area at once (they contend for the same tile locks and commit in
whatever order the locks give), and the map they leave is the serial order's, object for
object, with every session applied exactly once; sessions of two areas far apart applied by
two workers give each area's serial map too."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from hdmap.bundle.validate import read_session
from hdmap.lab.bench.workers import moved_session, moved_survey, run, save_sessions, state
from hdmap.lab.sim.oracle import OraclePerception
from hdmap.lab.sim.session import SimOptions
from hdmap.lab.sim.truth import load_cameras, load_world, map_objects
from hdmap.lab.sim.world import WorldSpec
from hdmap.lab.sim.write import simulate
from hdmap.pipeline.run import PipelineOptions, perceive_session
from hdmap.store.open import open_store
from tests.integration.conftest import empty_pg

pytestmark = pytest.mark.integration

SESSIONS = 5


@pytest.fixture(scope="module")
def drives(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Any]]:
    work = tmp_path_factory.mktemp("concurrent")
    res = simulate(work / "sim", SimOptions(sessions=SESSIONS, seed=5, fps=10.0,
                                            duration_s=25.0, render=False, train_every=0),
                   WorldSpec(seed=5))
    oracle = OraclePerception(load_world(work / "sim"), load_cameras(work / "sim"), seed=5)
    perceived = [perceive_session(read_session(res.bundle(s)), oracle, PipelineOptions())
                 for s in sorted(res.sessions, key=lambda s: s.t0_ns)]
    survey = map_objects(work / "sim" / "truth" / "hdmap_before.geojson")
    areas = {k: [moved_session(p, k) for p in perceived] for k in range(2)}
    return save_sessions(work / "sessions.pickle", areas, survey), survey


def applied(url: str, saved: Path, survey: list[Any], areas: int,
            plan: list[list[tuple[int, int]]], per_queue: int = 1) -> dict[str, Any]:
    empty_pg(url)
    store = open_store(url)
    for k in range(areas):
        store.import_objects(moved_survey(survey, k))
    timing = run(url, saved, plan, per_queue)
    got = state(store)
    got["applied"] = [sid for sid, ok, _ in timing["applied"] if ok]
    return got


def test_three_workers_on_the_same_tiles_leave_the_serial_map(
        pg_url: str, drives: tuple[Path, list[Any]]) -> None:
    saved, survey = drives
    queue = [[(0, i) for i in range(SESSIONS)]]
    serial = applied(pg_url, saved, survey, 1, queue)
    again = applied(pg_url, saved, survey, 1, queue, per_queue=3)
    assert len(serial["objects"]) > 20
    # the drives saw and missed objects: the order of applies could matter
    assert any(row[6] > 0 for row in serial["objects"])
    assert any(row[7] > 0 for row in serial["objects"])
    assert again["objects"] == serial["objects"]
    assert sorted(again["applied"]) == again["revisions"] == serial["revisions"]
    assert len(again["revisions"]) == SESSIONS  # each once: no lost and no double apply


def test_two_workers_on_other_tiles_leave_each_area_serial(
        pg_url: str, drives: tuple[Path, list[Any]]) -> None:
    saved, survey = drives
    serial = applied(pg_url, saved, survey, 2,
                     [[(k, i) for k in range(2) for i in range(SESSIONS)]])
    both = applied(pg_url, saved, survey, 2, [[(k, i) for i in range(SESSIONS)]
                                              for k in range(2)])
    assert both["objects"] == serial["objects"]
    assert len(both["revisions"]) == 2 * SESSIONS == len(set(both["applied"]))
    # the two areas are the same drives 5.5 km apart: the same map, ids prefixed
    area0 = [r[1:3] + r[5:] for r in both["objects"] if not r[0].startswith("a1-")]
    area1 = [r[1:3] + r[5:] for r in both["objects"] if r[0].startswith("a1-")]
    assert sorted(area0) == sorted(area1)
