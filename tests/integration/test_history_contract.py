"""The map's history (hdmap.ports.MapHistory), the same contract on every backend (memory,
SQLite, PostGIS): revisions, changes with before / after and evidence, filters and paging,
net diffs between revisions, an object's history, the current objects paged."""

from __future__ import annotations

import dataclasses
import sqlite3
import time
from pathlib import Path

import pytest

from hdmap.mapping.history import (
    ACTIONS,
    Box,
    ChangeFilter,
    ObjectFilter,
    TimeRange,
    horizontal_m,
)
from hdmap.mapping.types import MapDiff, Observation, Params, SessionEvidence
from hdmap.ports import MapHistory
from hdmap.store.open import MapRepository
from tests.integration import history_scene, scene
from tests.integration.history_scene import MOVED, PARAMS
from tests.integration.history_scene import sessions as _sessions


def _box(e0: float, n0: float, e1: float, n1: float) -> Box:
    lo, hi = scene.llh(e0, n0), scene.llh(e1, n1)
    return Box(lo[0], lo[1], hi[0], hi[1])


@pytest.fixture
def applied(store: MapRepository) -> tuple[MapHistory, list[MapDiff], int, int]:
    """The scene applied session by session; the MapDiffs the store returned; the clock
    before and after (ns)."""
    assert isinstance(store, MapHistory)
    store.import_objects(scene.survey())
    t0 = time.time_ns()
    diffs = [store.apply(ev, scene.region(), PARAMS) for ev in _sessions()]
    assert all(d.applied for d in diffs)
    return store, diffs, t0, time.time_ns()


def test_revisions_record_each_session_once(applied: tuple[MapHistory, list[MapDiff], int,
                                                            int], store: MapRepository) -> None:
    h, diffs, t0, t1 = applied
    revs = h.revisions()
    evs = _sessions()
    assert [r.revision for r in revs] == list(range(1, 9))
    assert [r.session_id for r in revs] == [e.session_id for e in evs]
    assert [r.t_ns for r in revs] == [e.t_ns for e in evs]
    applied_ns = [r.applied_ns for r in revs]
    assert applied_ns == sorted(applied_ns) and t0 - 1000 <= applied_ns[0] <= applied_ns[-1] <= t1
    assert [(r.n_adds, r.n_deletes, r.n_keeps) for r in revs] == [
        (len(d.adds), len(d.deletes), len(d.keeps)) for d in diffs]
    assert sum(r.n_moves for r in revs) == 1
    store.apply(evs[0], scene.region(), PARAMS)  # again: no new revision
    assert len(h.revisions()) == 8
    assert h.revision_at(t0 - 1) == 0 and h.revision_at(t1) == 8
    assert h.revision_at(applied_ns[3]) == 4


def test_changes_are_the_engines_adds_deletes_and_moves(
        applied: tuple[MapHistory, list[MapDiff], int, int]) -> None:
    h, diffs, _, _ = applied
    items, n = h.changes(ChangeFilter())
    assert n == len(items) == 4
    expect = {(rev, o.object_id, "add") for rev, d in enumerate(diffs, 1) for o in d.adds}
    expect |= {(rev, oid, "delete") for rev, d in enumerate(diffs, 1) for oid in d.deletes}
    got = {(c.revision, c.record.object_id, c.record.action) for c in items}
    assert got - {(1, MOVED, "move")} == expect
    assert {a for _, _, a in expect} == {"add", "delete"}  # the scene plants both
    assert (1, MOVED, "move") in got
    survey = {o.object_id: o for o in scene.survey()}
    revs = {r.revision: r for r in h.revisions()}
    for c in items:
        r = c.record
        assert c.session_id == revs[c.revision].session_id
        assert c.applied_ns == revs[c.revision].applied_ns
        if r.action == "delete":
            assert r.after is None and r.before == pytest.approx(survey[r.object_id].llh)
            assert r.cls == "post" and r.evidence.misses == 4  # deleting_threshold 3 exceeded
            # support 0, misses 4
            assert r.evidence.confidence == pytest.approx(1 - 1 / 6, abs=1e-4)
        elif r.action == "add":
            (added,) = diffs[c.revision - 1].adds
            assert r.before is None and r.after == pytest.approx(added.llh)
            assert r.cls == "cone" and r.evidence.support == added.support == 3
            assert r.evidence.sessions == tuple(sorted(added.seen_by))
            assert r.evidence.confidence == pytest.approx(4 / 5, abs=1e-4)
            assert r.evidence.first_seen_ns == added.first_seen_ns
        else:
            assert r.before is not None and r.after is not None
            assert horizontal_m(r.before, r.after) == pytest.approx(2.5, abs=0.01)
            assert r.before == pytest.approx(survey[MOVED].llh)


def test_change_filters_and_paging(applied: tuple[MapHistory, list[MapDiff], int, int]) -> None:
    h, _, _, _ = applied
    every, n_all = h.changes(ChangeFilter(actions=frozenset(ACTIONS)))
    assert n_all == len(every) > 4 and [c.change_id for c in every] == sorted(
        c.change_id for c in every)
    assert {c.record.action for c in every} == set(ACTIONS)
    for f in [ChangeFilter(box=_box(140, -5, 170, 6), actions=frozenset(ACTIONS)),
              ChangeFilter(classes=frozenset({"cone"})),
              ChangeFilter(actions=frozenset({"delete"})),
              ChangeFilter(session_id=every[0].session_id, actions=frozenset(ACTIONS)),
              ChangeFilter(rev_min=2, rev_max=5, actions=frozenset(ACTIONS)),
              ChangeFilter(time=TimeRange(start_ns=every[-1].applied_ns)),
              ChangeFilter(time=TimeRange(end_ns=every[0].applied_ns), actions=frozenset(ACTIONS)),
              ChangeFilter(box=dataclasses.replace(_box(-100, -100, 500, 100), min_h=1e4,
                                                   max_h=2e4), actions=frozenset(ACTIONS))]:
        items, n = h.changes(f)
        assert [c.change_id for c in items] == [c.change_id for c in every if f.matches(c)], f
        assert n == len(items)
        pages = [h.changes(f, limit=3, offset=k) for k in range(0, n + 3, 3)]
        assert [c for p, _ in pages for c in p] == items and all(m == n for _, m in pages)
    assert h.changes(ChangeFilter(classes=frozenset({"cone"})))[1] == 1
    assert h.changes(ChangeFilter(rev_min=5))[1] == 0  # the adds and deletes came earlier
    assert h.changes(ChangeFilter(box=_box(140, -5, 170, 6)))[1] == 1
    c = every[5]
    assert h.change(c.change_id) == c and h.change(10**9) is None


def test_diff_between_revisions_is_the_engines_changes_between_them(
        applied: tuple[MapHistory, list[MapDiff], int, int]) -> None:
    h, diffs, _, _ = applied
    for a, b in [(0, 8), (0, 2), (2, 4), (3, 8), (4, 8)]:
        got = {(e.object_id, e.action) for e in h.diff(a, b)}
        expect = {(o.object_id, "create") for d in diffs[a:b] for o in d.adds}
        expect |= {(oid, "delete") for d in diffs[a:b] for oid in d.deletes}
        if a == 0:
            expect.add((MOVED, "modify"))
        assert got == expect, (a, b)
    full = {e.object_id: e for e in h.diff(0, 8)}
    assert full["post-03"].old == pytest.approx(scene.llh(30, 8)) and full["post-03"].new is None
    (cone,) = [e for e in full.values() if e.cls == "cone"]
    assert cone.old is None and cone.new is not None and cone.evidence.support == 5
    assert cone.revision == 5  # the last revision that touched it: the fifth sighting
    near_cone = h.diff(0, 8, _box(140, -5, 170, 6))
    assert [e.object_id for e in near_cone] == [cone.object_id]
    assert {e.object_id for e in h.diff(0, 8, _box(-5, -20, 35, 20))} == {"post-03"}


def test_object_history_and_objects(applied: tuple[MapHistory, list[MapDiff], int, int],
                                    store: MapRepository) -> None:
    h, _, _, _ = applied
    hist = h.object_history("post-03")
    assert [c.revision for c in hist] == sorted(c.revision for c in hist)
    assert [c.record.action for c in hist][:4] == ["update", "update", "update", "delete"]
    moved = h.object_history(MOVED)
    assert [c.record.action for c in moved] == ["move"] + ["keep"] * 7
    assert [c.session_id for c in moved] == [e.session_id for e in _sessions()]
    assert h.object_history("nothing") == []

    objs, n = h.objects(ObjectFilter())
    assert n == len(objs) == len(store.all_objects()) == 41
    assert [s.obj for s in objs] == store.all_objects()
    box = _box(45, -20, 125, 20)
    inside, n_in = h.objects(ObjectFilter(box=box))
    assert [s.obj.object_id for s in inside] == [f"post-{i:02d}" for i in range(5, 13)]
    assert n_in == 8
    pages = [h.objects(ObjectFilter(box=box), limit=3, offset=k)[0] for k in (0, 3, 6)]
    assert [s for p in pages for s in p] == inside
    cone = next(s for s in objs if s.obj.cls == "cone")
    assert cone.source == "phone" and cone.revision == 5 and h.object(cone.obj.object_id) == cone
    post = h.object("post-05")
    assert post is not None and post.source == "survey" and post.revision == 8
    assert h.object("post-03") is not None and h.object("post-03").revision == 4  # type: ignore[union-attr]
    assert h.object("nope") is None
    assert h.objects(ObjectFilter(status="deleted"))[1] == 2
    assert h.objects(ObjectFilter(classes=frozenset({"cone"})))[1] == 1
    # a time range keeps objects whose first-to-last-seen extent meets it
    seen_early = h.objects(ObjectFilter(time=TimeRange(end_ns=1000)))[0]
    assert seen_early and all((s.obj.first_seen_ns or 0) <= 1000 for s in seen_early)
    assert h.objects(ObjectFilter(time=TimeRange(start_ns=10**6)))[1] == 0


def test_an_unseen_session_still_makes_a_revision(store: MapRepository) -> None:
    assert isinstance(store, MapHistory)
    store.import_objects(scene.survey())
    o = Observation("x:cone:0", "x", "dev", 5, "cone", scene.llh(1, 1))
    store.apply(SessionEvidence("x", 5, (o,), frozenset()), scene.region(), Params())
    (rev,) = store.revisions()
    assert (rev.session_id, rev.n_adds, rev.n_deletes) == ("x", 0, 0)
    assert store.changes(ChangeFilter(actions=frozenset(ACTIONS))) == ([], 0)


def test_a_version_1_sqlite_file_is_migrated(tmp_path: Path) -> None:
    """A file written before the history columns: its changes read back with the class and
    place of their object."""
    from hdmap.store.sqlite import DDL, SCHEMA_VERSION, SqliteMapStore

    path = tmp_path / "old.sqlite"
    c = sqlite3.connect(path)
    c.executescript(DDL)
    c.execute("INSERT INTO meta VALUES ('schema_version', '1')")
    c.execute("INSERT INTO map_objects (object_id, cls, lat, lon, h, source, status, support, "
              "misses, seen_by, missed_by) VALUES ('p', 'post', 51.0, -114.0, 1.0, 'survey', "
              "'deleted', 0, 4, '[]', '[]')")
    c.execute("INSERT INTO map_revisions (session_id, t_ns, applied_at, n_adds, n_deletes, "
              "n_keeps) VALUES ('s', 5, '2026-12-12 10:00:00', 0, 1, 0)")
    c.execute("INSERT INTO map_changes (revision, object_id, kind) VALUES (1, 'p', 'delete')")
    c.commit()
    c.close()
    store = SqliteMapStore(path)
    assert store.schema_version() == SCHEMA_VERSION == 8
    (ch,), n = store.changes(ChangeFilter())
    assert n == 1 and ch.record.cls == "post" and ch.record.position == (51.0, -114.0, 1.0)
    assert ch.applied_ns == 1_797_069_600 * 10**9  # 2026-12-12T10:00:00Z
    assert SqliteMapStore(path).schema_version() == 8  # opening again changes nothing


def test_a_version_3_sqlite_file_keeps_its_decisions_and_their_reviewers(
        tmp_path: Path) -> None:
    """A file written before the review feedback: each proposal gets the reviewer of its last
    decision, and no rejection feedback (it was never recorded)."""
    from hdmap.store.sqlite import DDL, MIGRATIONS, SqliteMapStore

    path = tmp_path / "v3.sqlite"
    c = sqlite3.connect(path)
    c.executescript(DDL)
    for v in (2, 3):
        for stmt in MIGRATIONS[v]:
            c.execute(stmt)
    c.execute("INSERT INTO meta VALUES ('schema_version', '3')")
    c.execute("INSERT INTO change_proposals (change_id, revision, kind, object_id, status, "
              "version, created_ns, decided_ns) VALUES (1, 1, 'delete', 'p', 'rejected', 3, 5, "
              "7), (2, 1, 'delete', 'q', 'pending', 1, 5, NULL)")
    c.executemany("INSERT INTO review_decisions (proposal_id, action, from_status, to_status, "
                  "comment, reviewer, decided_ns) VALUES (1, ?, ?, ?, '', ?, ?)",
                  [("accept", "pending", "accepted", "key-a", 6),
                   ("reopen", "accepted", "pending", "key-b", 6),
                   ("reject", "pending", "rejected", "key-c", 7)])
    c.commit()
    c.close()
    store = SqliteMapStore(path)
    assert store.schema_version() == 8
    p, q = store.proposal(1), store.proposal(2)
    assert p is not None and q is not None
    assert (p.status, p.decided_by, q.decided_by) == ("rejected", "key-c", None)


def test_objects_keep_their_imported_attributes(store: MapRepository) -> None:
    assert isinstance(store, MapHistory)
    survey = scene.survey()
    store.import_objects(survey, [{"asset": f"A{i}", "height_m": 1.2} for i in range(len(survey))])
    for ev in history_scene.sessions()[:4]:
        store.apply(ev, scene.region(), PARAMS)
    got = {s.obj.object_id: s.attributes for s in store.objects(ObjectFilter())[0]}
    assert got["post-07"] == {"asset": "A7", "height_m": 1.2}
    assert all(v == {} for k, v in got.items() if k.startswith("add:"))
    one = store.object("post-39")
    assert one is not None and one.attributes == {"asset": "A39", "height_m": 1.2}
