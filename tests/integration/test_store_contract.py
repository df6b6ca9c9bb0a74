"""The repository contract, run against every backend (memory, SQLite, PostGIS)."""

from __future__ import annotations

import random
from pathlib import Path

import pytest

from hdmap.mapping.derive import replay
from hdmap.mapping.types import MapObject, Observation, Params, SessionEvidence
from hdmap.ports import Region
from hdmap.store.open import MapRepository, open_store
from tests.integration import scene
from tests.integration.conftest import empty_pg


def _state(objs: list[MapObject]) -> list[tuple[object, ...]]:
    return sorted((o.object_id, o.cls, o.status, o.support, o.misses, round(o.llh[0], 9),
                   round(o.llh[1], 9), tuple(sorted(o.seen_by)), tuple(sorted(o.missed_by)))
                  for o in objs)


def test_region_query_returns_exactly_the_objects_inside(store: MapRepository) -> None:
    assert store.import_objects(scene.survey()) == 40
    lo, hi = scene.llh(45, -20), scene.llh(125, 20)  # posts 5..12
    got = {o.object_id for o in store.objects_in(Region(lo[0], lo[1], hi[0], hi[1]))}
    assert got == {f"post-{i:02d}" for i in range(5, 13)}
    assert store.count() == 40
    assert {o.object_id for o in store.survey_objects_in(scene.region())} == {
        o.object_id for o in scene.survey()}


def test_apply_matches_the_pure_engine(store: MapRepository) -> None:
    store.import_objects(scene.survey())
    params = Params()
    evs = scene.sessions()
    for ev in evs:
        assert store.apply(ev, scene.region(), params).applied
    expect = replay(scene.survey(), evs, params)
    assert _state(store.all_objects()) == _state(expect.objects)
    final = {o.object_id: o for o in store.all_objects()}
    assert all(final[r].status == "deleted" for r in scene.REMOVED)
    added = [o for o in final.values() if o.object_id.startswith("add:")]
    assert [o.cls for o in added] == ["cone"] and added[0].support == 5


def test_a_session_applied_twice_counts_once(store: MapRepository) -> None:
    store.import_objects(scene.survey())
    ev = scene.sessions(1)[0]
    first = store.apply(ev, scene.region(), Params())
    before = _state(store.all_objects())
    again = store.apply(ev, scene.region(), Params())
    assert first.applied and not again.applied
    assert _state(store.all_objects()) == before
    assert all(o.support <= 1 for o in store.all_objects())


def test_arrival_order_does_not_matter(store: MapRepository) -> None:
    store.import_objects(scene.survey())
    evs = scene.sessions()
    shuffled = evs[:]
    random.Random(3).shuffle(shuffled)
    for ev in shuffled:
        store.apply(ev, scene.region(), Params())
    assert _state(store.all_objects()) == _state(replay(scene.survey(), evs, Params()).objects)


def test_candidates_wait_for_support(store: MapRepository) -> None:
    store.import_objects(scene.survey())
    for ev in scene.sessions(2):
        store.apply(ev, scene.region(), Params())
    cands = store.candidates_in(scene.region())
    assert [c.observation.cls for c in cands] == ["cone", "cone"]
    assert not [o for o in store.all_objects() if o.object_id.startswith("add:")]


@pytest.mark.parametrize("backend", ["sqlite", "postgis"])
def test_bad_evidence_changes_nothing(backend: str, tmp_path: Path,
                                      request: pytest.FixtureRequest) -> None:
    """A database constraint fails half-way: the transaction leaves no trace."""
    url = str(tmp_path / "m.sqlite")
    if backend == "postgis":
        url = request.getfixturevalue("pg_url")
        empty_pg(url)
    store = open_store(url)
    store.import_objects(scene.survey())
    ev = scene.sessions(1)[0]
    dup = ev.observations[0]
    bad = SessionEvidence(ev.session_id, ev.t_ns, (*ev.observations, dup), ev.visible_ids)
    before = _state(store.all_objects())
    with pytest.raises(Exception, match=r"(?i)unique|duplicate"):
        store.apply(bad, scene.region(), Params())
    assert _state(store.all_objects()) == before
    assert store.apply(ev, scene.region(), Params()).applied  # the session was not recorded


def test_observation_round_trip(store: MapRepository) -> None:
    store.import_objects(scene.survey())
    o = Observation("x:cone:0", "x", "dev", 5, "cone", scene.llh(1, 1), n_frames=3,
                    mean_confidence=0.7, gnss_h_acc_m=4.2, view_en_m=(10.0, -2.5))
    store.apply(SessionEvidence("x", 5, (o,), frozenset()), scene.region(), Params())
    (c,) = store.candidates_in(scene.region())
    assert c.observation == o


def test_postgis_radius_and_polygon_queries(pg_url: str) -> None:
    """Known answers: posts sit every 10 m east at +-8 m north of the scene's origin."""
    empty_pg(pg_url)
    from hdmap.store.postgis import PostgisMapStore

    store = PostgisMapStore(pg_url)
    store.import_objects(scene.survey())
    lat, lon, _ = scene.llh(100, 0)  # between post-10 (-8 m) and post-11 (110 m, +8 m)
    near = {o.object_id for o in store.objects_near(lat, lon, 13.0)}
    # distances: post-09 (90, 8) 12.8 m, post-10 (100, -8) 8 m, post-11 (110, 8) 12.8 m
    assert near == {"post-09", "post-10", "post-11"}
    assert {o.object_id for o in store.objects_near(lat, lon, 9.0)} == {"post-10"}
    corners = [scene.llh(e, n) for e, n in ((45, -20), (125, -20), (125, 0), (45, 0))]
    ring = ", ".join(f"{c[1]!r} {c[0]!r}" for c in [*corners, corners[0]])
    inside = {o.object_id for o in store.objects_in_polygon(f"POLYGON(({ring}))")}
    assert inside == {f"post-{i:02d}" for i in (6, 8, 10, 12)}  # even posts lie south
