"""The incremental apply (``Params.apply_mode = "incremental"``, hdmap.store.incremental) on
real SQLite and PostGIS stores: on the benchmark's oracle drives its map is, object for
object, the map of a replay from scratch with the same frozen model (applied by the replay
path of another store); a session applied twice counts once; sessions arriving out of
recording order take the replay fallback and end in the same map; a refit replays only
when the model moved; a schema-4 SQLite file upgrades and applies incrementally."""

from __future__ import annotations

import dataclasses
import json
import random
import sqlite3
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from hdmap.bundle.validate import read_session
from hdmap.lab.sim.oracle import OraclePerception
from hdmap.lab.sim.session import SimOptions
from hdmap.lab.sim.truth import load_cameras, load_world, map_objects
from hdmap.lab.sim.world import WorldSpec
from hdmap.lab.sim.write import simulate
from hdmap.mapping.derive import frozen
from hdmap.mapping.types import MapObject, Params
from hdmap.pipeline.run import PerceivedSession, PipelineOptions, map_perceived, perceive_session
from hdmap.store.incremental import map_differences, model_from
from hdmap.store.open import MapRepository, open_store
from hdmap.store.sqlite import DDL, MIGRATIONS
from tests.integration import scene
from tests.integration.conftest import empty_pg

INCREMENTAL = Params(delete_rule="evidence", apply_mode="incremental")
SEED = 97


@pytest.fixture(scope="module")
def drives(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[PerceivedSession]]:
    """Eight 30 s drives of the benchmark's town (``scripts/bench_apply.py``), perceived by
    the simulator's oracle, in recording order; and the surveyed map."""
    work = tmp_path_factory.mktemp("drives")
    res = simulate(work / "sim", SimOptions(sessions=8, seed=SEED, fps=10.0, duration_s=30.0,
                                            render=False, train_every=0), WorldSpec(seed=SEED))
    oracle = OraclePerception(load_world(work / "sim"), load_cameras(work / "sim"), seed=SEED)
    out = [perceive_session(read_session(res.bundle(s)), oracle, PipelineOptions())
           for s in sorted(res.sessions, key=lambda s: s.t0_ns)]
    return work / "sim" / "truth" / "hdmap_before.geojson", out


@pytest.fixture(params=["sqlite", "postgis"])
def two_urls(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[tuple[str, str]]:
    """Two empty stores of one backend."""
    if request.param == "sqlite":
        yield str(tmp_path / "a.sqlite"), str(tmp_path / "b.sqlite")
        return
    from tests.integration.conftest import ADMIN_URL
    from tests.integration.stack import fresh_pg

    url: str = request.getfixturevalue("pg_url")
    empty_pg(url)
    with fresh_pg(ADMIN_URL) as other:
        yield url, other


def stored_model(store: MapRepository) -> Any:
    """The frozen model a store keeps (read from its engine_state table)."""
    url = getattr(store, "path", None)
    if url is not None:
        with sqlite3.connect(url) as c:
            return model_from(c.execute("SELECT value FROM engine_state WHERE key = 'model'")
                              .fetchone()[0])
    from sqlalchemy import text

    with store.engine.begin() as c:  # type: ignore[attr-defined]
        return model_from(c.execute(text("SELECT value FROM engine_state WHERE key = 'model'"))
                          .scalar_one())


def fields(objs: list[MapObject]) -> list[tuple[object, ...]]:
    return sorted((o.object_id, o.cls, o.status, o.support, o.misses,
                   tuple(sorted(o.seen_by)), tuple(sorted(o.missed_by)),
                   round(o.existence_llr, 9), round(o.llh[0], 9), round(o.llh[1], 9))
                  for o in objs)


def test_incremental_map_is_the_replay_of_the_same_frozen_model(
        drives: tuple[Path, list[PerceivedSession]], two_urls: tuple[str, str]) -> None:
    survey, sessions = drives
    inc, ref = (open_store(u) for u in two_urls)
    inc.import_objects(map_objects(survey))
    for p in sessions:
        assert map_perceived(p, inc, PipelineOptions(params=INCREMENTAL)).applied
    model = stored_model(inc)
    # the replay path (every apply re-derives the closure from scratch) with that model
    replayed = frozen(Params(delete_rule="evidence"), model)
    ref.import_objects(map_objects(survey))
    for p in sessions:
        map_perceived(p, ref, PipelineOptions(params=replayed))
    final = inc.all_objects()
    assert map_differences(final, ref.all_objects()) == []
    assert fields(final) == fields(ref.all_objects())
    assert map_differences(final, inc.replayed(INCREMENTAL)) == []  # type: ignore[attr-defined]
    # the drives change the map (the town has added objects; removed ones collect misses)
    assert any(o.object_id.startswith("add:") and o.status == "active" for o in final)
    assert any(o.missed_by for o in final)
    assert any(o.existence_llr != 0.0 for o in final)  # the estimate is kept


def test_a_session_applied_twice_counts_once(
        drives: tuple[Path, list[PerceivedSession]], tmp_path: Path) -> None:
    survey, sessions = drives
    store = open_store(str(tmp_path / "m.sqlite"))
    store.import_objects(map_objects(survey))
    opts = PipelineOptions(params=INCREMENTAL)
    for p in sessions[:3]:
        map_perceived(p, store, opts)
    before = fields(store.all_objects())
    assert not map_perceived(sessions[1], store, opts).applied
    assert not map_perceived(sessions[2], store, opts).applied
    assert fields(store.all_objects()) == before
    assert len(store.revisions()) == 3  # type: ignore[attr-defined]


def test_sessions_out_of_order_take_the_replay_and_end_in_the_same_map(
        store_url: str) -> None:
    if store_url == "memory":
        pytest.skip("the memory store has no incremental state")
    params = dataclasses.replace(INCREMENTAL)
    evs = scene.sessions()
    in_order = open_store(store_url)
    in_order.import_objects(scene.survey())
    for ev in evs:
        assert in_order.apply(ev, scene.region(), params).applied
    expect = fields(in_order.all_objects())
    assert any(o.status == "deleted" for o in in_order.all_objects())
    if store_url.startswith("postgresql"):
        empty_pg(store_url)
        shuffled = open_store(store_url)
    else:
        shuffled = open_store(store_url + ".2")
    shuffled.import_objects(scene.survey())
    order = evs[:]
    random.Random(3).shuffle(order)
    assert [e.t_ns for e in order] != sorted(e.t_ns for e in order)
    for ev in order:
        shuffled.apply(ev, scene.region(), params)
    assert fields(shuffled.all_objects()) == expect


def test_refit_replays_only_when_the_model_moved(
        drives: tuple[Path, list[PerceivedSession]], tmp_path: Path) -> None:
    survey, sessions = drives
    store = open_store(str(tmp_path / "m.sqlite"))
    store.import_objects(map_objects(survey))
    for p in sessions:
        map_perceived(p, store, PipelineOptions(params=INCREMENTAL))
    first = store.refit(INCREMENTAL, tolerance=1e-6)  # type: ignore[attr-defined]
    assert first.sessions == len(sessions)
    after = store.all_objects()
    assert map_differences(after, store.replayed(INCREMENTAL)) == []  # type: ignore[attr-defined]
    again = store.refit(INCREMENTAL, tolerance=1e-6)  # type: ignore[attr-defined]
    assert again.change <= 1e-6 and not again.replayed
    assert fields(store.all_objects()) == fields(after)
    if first.replayed:  # the fit moved the model: the map is that of the fitted replay
        full = open_store(str(tmp_path / "full.sqlite"))
        full.import_objects(map_objects(survey))
        for p in sessions:
            map_perceived(p, full, PipelineOptions(params=Params(delete_rule="evidence")))
        assert fields(store.all_objects()) == fields(full.all_objects())


def test_a_schema_4_file_upgrades_and_applies_incrementally(tmp_path: Path) -> None:
    path = tmp_path / "old.sqlite"
    c = sqlite3.connect(path, isolation_level=None)
    c.executescript(DDL)
    c.execute("INSERT INTO meta VALUES ('schema_version', '4')")
    for v in (2, 3, 4):
        for stmt in MIGRATIONS[v]:
            c.execute(stmt)
    c.executemany(
        "INSERT INTO map_objects (object_id, cls, lat, lon, h, source, survey_lat, survey_lon, "
        "survey_h, attributes, status, support, misses, seen_by, missed_by) VALUES (?, ?, ?, ?, "
        "?, 'survey', ?, ?, ?, '{}', 'active', 0, 0, '[]', '[]')",
        [(o.object_id, o.cls, *o.llh, *o.llh) for o in scene.survey()])
    c.close()
    store = open_store(f"sqlite:///{path}")
    assert store.schema_version() == 8  # type: ignore[attr-defined]
    for ev in scene.sessions():
        assert store.apply(ev, scene.region(), INCREMENTAL).applied
    ref = open_store(str(tmp_path / "new.sqlite"))
    ref.import_objects(scene.survey())
    for ev in scene.sessions():
        ref.apply(ev, scene.region(), INCREMENTAL)
    assert fields(store.all_objects()) == fields(ref.all_objects())
    with sqlite3.connect(path) as c:
        model = json.loads(c.execute("SELECT value FROM engine_state WHERE key = 'model'")
                           .fetchone()[0])
        assert "q_frame" in model
        assert c.execute("SELECT count(*) FROM matched_confidences").fetchone()[0] > 0


def test_refit_every_n_applies_and_the_cli_refit(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from hdmap.cli.main import app

    path = tmp_path / "m.sqlite"
    store = open_store(str(path))
    store.import_objects(scene.survey())
    params = dataclasses.replace(INCREMENTAL, refit_every=3, refit_tolerance=0.0)
    for ev in scene.sessions():  # 8 sessions: the first replays, then 7 fast ones
        store.apply(ev, scene.region(), params)
    with sqlite3.connect(path) as c:
        state = dict(c.execute("SELECT key, value FROM engine_state").fetchall())
        refits = c.execute("SELECT count(*) FROM map_revisions WHERE session_id LIKE "
                           "'refit-%'").fetchone()[0]
    # counted, not run inside the apply: the refit is a task of its own (hdmap.service.refit)
    assert (state["applies_since_refit"], refits) == ("7", 0)
    assert store.refit_due(params)  # type: ignore[attr-defined]
    assert not store.refit_due(dataclasses.replace(params, refit_every=8))  # type: ignore[attr-defined]
    store.refit(params, 0.0)  # type: ignore[attr-defined]
    assert not store.refit_due(params)  # type: ignore[attr-defined]
    replayed = store.replayed(params)  # type: ignore[attr-defined]
    assert map_differences(store.all_objects(), replayed) == []
    out = CliRunner().invoke(app, ["map", "refit", "--map", str(path), "--tolerance", "0"])
    assert out.exit_code == 0, out.output
    assert "refit on 8 sessions" in " ".join(out.output.split())
    out = CliRunner().invoke(app, ["map", "refit", "--map", str(path), "--tolerance", "0"])
    assert "within the tolerance, map unchanged" in " ".join(out.output.split())


def _a_version_5_file(c: sqlite3.Connection) -> None:
    c.executescript(DDL)
    c.execute("INSERT INTO meta VALUES ('schema_version', '5')")
    for v in (2, 3, 4, 5):
        for stmt in MIGRATIONS[v]:
            c.execute(stmt)


def _a_version_6_file(c: sqlite3.Connection) -> None:
    """Version 6: generated from the schema, the sets still JSON lists in map_objects."""
    from hdmap.store.sqlite_schema import ddl

    for stmt in ddl():
        c.execute(stmt)
    c.execute("DROP TABLE object_sessions")
    for k in ("seen", "missed"):
        c.execute(f"ALTER TABLE map_objects ADD COLUMN {k}_by TEXT NOT NULL DEFAULT '[]'")
    c.execute("INSERT INTO meta VALUES ('schema_version', '6')")


@pytest.mark.parametrize("version", [5, 6])
def test_an_old_file_moves_the_session_sets_to_rows(tmp_path: Path, version: int) -> None:
    """Opened, a version 5 or 6 file's JSON lists become rows of object_sessions and the
    columns go (version 7; sqlite_versions.MOVES)."""
    path = tmp_path / f"v{version}.sqlite"
    c = sqlite3.connect(path, isolation_level=None)
    (_a_version_5_file if version == 5 else _a_version_6_file)(c)
    c.execute("INSERT INTO map_objects (object_id, cls, lat, lon, h, source, attributes, "
              "status, support, misses, revision, existence_llr, seen_by, missed_by) VALUES "
              "('p', 'post', 51.0, -114.0, 1.0, 'survey', '{}', 'active', 2, 1, 0, 0, "
              "'[\"s1\", \"s2\"]', '[\"s3\"]')")
    c.close()
    store = open_store(f"sqlite:///{path}")
    assert store.schema_version() == 8  # type: ignore[attr-defined]
    (o,) = store.all_objects()
    assert (o.seen_by, o.missed_by) == ({"s1", "s2"}, {"s3"})
    with sqlite3.connect(path) as c:
        cols = {r[1] for r in c.execute("PRAGMA table_info(map_objects)")}
        assert "seen_by" not in cols and "missed_by" not in cols
        assert c.execute("SELECT count(*) FROM object_sessions").fetchone()[0] == 3


def test_the_fast_path_appends_session_rows(
        drives: tuple[Path, list[PerceivedSession]], tmp_path: Path) -> None:
    """A fast apply adds one row per object the session saw or missed (and the rows of an
    object it added) and removes none; the rows are the objects' sets."""
    survey, sessions = drives
    path = tmp_path / "m.sqlite"
    store = open_store(str(path))
    store.import_objects(map_objects(survey))
    opts = PipelineOptions(params=INCREMENTAL)
    for p in sessions[:-1]:
        map_perceived(p, store, opts)
    with sqlite3.connect(path) as c:
        before = set(c.execute("SELECT object_id, kind, session_id FROM object_sessions"))
    last = sessions[-1]
    map_perceived(last, store, opts)
    with sqlite3.connect(path) as c:
        after = set(c.execute("SELECT object_id, kind, session_id FROM object_sessions"))
    added = after - before
    old_ids = {o for o, _, _ in before}
    assert before <= after and added
    assert {s for o, _, s in added if o in old_ids} == {last.session_id}
    final = store.all_objects()
    assert after == {(o.object_id, k, s) for o in final
                     for k, ids in (("seen", o.seen_by), ("missed", o.missed_by)) for s in ids}
    assert {(o, k) for o, k, s in added if s == last.session_id} == {
        (o.object_id, k) for o in final for k, ids in (("seen", o.seen_by),
                                                      ("missed", o.missed_by))
        if last.session_id in ids}


def test_the_refit_task_runs_on_a_mapping_worker_when_due(tmp_path: Path) -> None:
    """``HDMAP_REFIT_EVERY`` applies counted, the mapping job's end sends ``hdmap.refit``; a
    real ``mapping`` worker refits (and, the model having moved, replays); the count is
    back to 0 and the map is the replay of the refitted model."""
    import time

    from hdmap.config import Settings
    from hdmap.service.context import AppContext
    from hdmap.service.refit import refit_store, send_refit_if_due
    from tests.integration.stack import stack

    env = {"HDMAP_APPLY_MODE": "incremental", "HDMAP_REFIT_EVERY": "3",
           "HDMAP_REFIT_TOLERANCE": "0"}
    data = tmp_path / "data"
    ctx = AppContext(Settings(data_dir=data, apply_mode="incremental", refit_every=3,
                              refit_tolerance=0.0))
    params = ctx.pipeline_options.params
    store = ctx.map_store
    store.import_objects(scene.survey())
    evs = scene.sessions(12)
    store.apply(evs[0], scene.region(), params)  # the replay path: fits the model
    store.apply(evs[1], scene.region(), params)
    assert not send_refit_if_due(ctx)  # one fast apply: not due
    assert refit_store(ctx) is None
    for ev in evs[2:]:
        store.apply(ev, scene.region(), params)
    assert store.refit_due(params)  # type: ignore[attr-defined]
    assert send_refit_if_due(ctx)
    with stack(data, env, workers=0) as s:
        s.start_worker(queues="mapping")
        deadline = time.monotonic() + 120
        while store.refit_due(params) and time.monotonic() < deadline:  # type: ignore[attr-defined]
            time.sleep(0.5)
        assert not store.refit_due(params), s.logs()  # type: ignore[attr-defined]
        assert "refit: change" in s.logs()
    assert refit_store(ctx) is None  # done: not due again
    assert map_differences(store.all_objects(), store.replayed(params)) == []  # type: ignore[attr-defined]


def test_a_far_area_s_confidence_floor_is_the_replay_s(tmp_path: Path) -> None:
    """``promote``'s confidence floor is fitted and frozen with the model, so the fast path
    (which reads the sessions of one region) and a replay from scratch (all sessions) gate
    a cluster alike. Here the scene's sessions match posts at confidence 1.0 (the floor of
    posts: 1.0); three later sessions 5 km away see a new post at 0.6 and match nothing.
    With a floor made of the matched confidences of the sessions touching the region the
    fast path found none there and added the post, where the replay kept it pending."""
    from hdmap.mapping.types import Observation, SessionEvidence
    from hdmap.ports import Region

    store = open_store(str(tmp_path / "m.sqlite"))
    store.import_objects(scene.survey())
    for ev in scene.sessions(4):
        assert store.apply(ev, scene.region(), INCREMENTAL).applied
    far = scene.llh(5000.0, 0.0)
    box = Region.around(far[0], far[1], 100.0)
    for k in range(3):
        sid = f"00000000-0000-4000-9000-{k:012d}"
        t = 10**9 * (k + 1)
        obs = (Observation(f"{sid}:post:0", sid, "dev9", t, "post",
                           scene.llh(5000.0 + 0.1 * k, 0.0), n_frames=5,
                           mean_confidence=0.6),)
        assert store.apply(SessionEvidence(sid, t, obs, frozenset()), box, INCREMENTAL).applied
    final = store.all_objects()
    assert map_differences(final, store.replayed(INCREMENTAL)) == []  # type: ignore[attr-defined]
    assert not any(o.object_id.startswith("add:") and o.cls == "post" for o in final)
