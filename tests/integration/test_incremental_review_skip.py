"""The incremental apply's pending clusters after a reviewer's decision, on real SQLite and
PostGIS stores: a hydrant cluster held back by a cone on its spot (the other-class guard) is
added once a reviewer rejects the cone, at the next fast apply that passes there without
seeing the hydrant again, as a replay from scratch has it. promote skips the clusters a
step cannot have changed (``hdmap.mapping.promote.Unchanged``); a decision changes the
map outside any step, so the store keeps its place (``hdmap.store.incremental.DIRTY_KEY``)
and the next fast step there re-judges the clusters around it."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from hdmap.geo.geodesy import geodetic_from_enu
from hdmap.mapping.types import MapObject, Observation, Params, SessionEvidence
from hdmap.ports import Region
from hdmap.store.incremental import map_differences
from hdmap.store.open import MapRepository, open_store
from tests.integration.conftest import empty_pg

pytestmark = pytest.mark.integration

ORIGIN = np.array([51.0466, -114.0719, 1048.0])
PARAMS = Params(delete_rule="evidence", apply_mode="incremental")


def llh(e: float, n: float) -> tuple[float, float, float]:
    p = geodetic_from_enu(np.array([e, n, 1.0]), ORIGIN)
    return float(p[0]), float(p[1]), float(p[2])


def box(e0: float, n0: float, e1: float, n1: float) -> Region:
    lo, hi = llh(e0, n0), llh(e1, n1)
    return Region(lo[0], lo[1], hi[0], hi[1])


HERE, FAR = box(-50, -50, 250, 50), box(3000, -50, 3300, 50)
SURVEY = [MapObject(f"post-{i}", "post", llh(20.0 * i, 8.0)) for i in range(10)]
SURVEY_FAR = [MapObject(f"far-{i}", "post", llh(3000 + 20.0 * i, 8.0)) for i in range(10)]


def session(k: int, cone: bool, hydrant: bool, far: bool = False) -> SessionEvidence:
    sid = f"00000000-0000-4000-8000-{k:012d}"
    rng = np.random.default_rng(k)
    posts = SURVEY_FAR if far else SURVEY
    e0 = 3000.0 if far else 0.0
    obs = [Observation(f"{sid}:post:{i}", sid, "dev", 1000 + k, "post",
                       llh(e0 + 20.0 * i + rng.normal(0, 0.3), 8.0 + rng.normal(0, 0.3)),
                       n_frames=5) for i in range(len(posts))]
    if cone:
        obs.append(Observation(f"{sid}:cone:0", sid, "dev", 1000 + k, "cone",
                               llh(100.0 + rng.normal(0, 0.1), 3.0), n_frames=5))
    if hydrant:
        obs.append(Observation(f"{sid}:hydrant:0", sid, "dev", 1000 + k, "hydrant",
                               llh(100.2 + rng.normal(0, 0.05), 3.1), n_frames=5))
    return SessionEvidence(sid, 1_000_000 * (k + 1), tuple(obs),
                           frozenset(p.object_id for p in posts))


@pytest.fixture(params=["sqlite", "postgis"])
def store(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[MapRepository]:
    if request.param == "sqlite":
        yield open_store(f"sqlite:///{tmp_path / 'map.sqlite'}")
        return
    url: str = request.getfixturevalue("pg_url")
    empty_pg(url)
    yield open_store(url)


def test_a_rejected_cone_lets_the_held_hydrant_in_at_the_next_fast_apply(
        store: MapRepository) -> None:
    store.import_objects(SURVEY + SURVEY_FAR)
    # the cone: sessions 0-2 (added at 2); the hydrant on its spot: sessions 1-3 (held at 3)
    for k, (cone, hydrant) in enumerate([(True, False), (True, True), (True, True),
                                         (False, True)]):
        store.apply(session(k, cone, hydrant), HERE, PARAMS)
    objs = {o.object_id: o for o in store.all_objects()}
    cones = [o for o in objs.values() if o.cls == "cone" and o.status == "active"]
    assert len(cones) == 1 and not any(o.cls == "hydrant" for o in objs.values())
    (add,) = [p for p in store.proposals()[0]  # type: ignore[attr-defined]
              if p.kind == "add" and p.object_id == cones[0].object_id]
    if add.status == "auto_applied":
        store.decide(add.proposal_id, "reopen", "key-a", "look", add.version)  # type: ignore[attr-defined]
        add = store.proposal(add.proposal_id)  # type: ignore[attr-defined]
    store.decide(add.proposal_id, "reject", "key-a", "a bin", add.version)  # type: ignore[attr-defined]
    store.apply(session(4, False, False, far=True), FAR, PARAMS)  # new rejections: replayed
    store.apply(session(5, False, False), HERE, PARAMS)  # fast; passes there, no hydrant
    final = store.all_objects()
    hydrants = [o for o in final if o.cls == "hydrant" and o.status == "active"]
    assert len(hydrants) == 1, "the hydrant the cone held stayed pending"
    # as a replay from scratch (which never adds the rejected cone; the store keeps it
    # off the map as a deleted row)
    replayed = store.replayed(PARAMS)  # type: ignore[attr-defined]
    kept = [o for o in final if o.object_id != add.object_id]
    assert add.object_id not in {o.object_id for o in replayed}
    assert map_differences(kept, replayed) == []
