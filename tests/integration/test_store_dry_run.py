"""``apply(..., dry_run=True)`` on every store: the diff it would make, and nothing written
(what ``hdmap process --dry-run`` relies on)."""

from __future__ import annotations

import pytest

from hdmap.mapping.types import Params
from hdmap.store.open import MapRepository
from tests.integration import scene

pytestmark = pytest.mark.integration


def test_dry_run_returns_the_diff_and_writes_nothing(store: MapRepository) -> None:
    store.import_objects(scene.survey())
    params = Params(delete_rule="visible")  # "the fourth miss deletes", below
    evs = scene.sessions()
    for ev in evs[:3]:
        store.apply(ev, scene.region(), params)
    before = store.all_objects()
    dry = store.apply(evs[3], scene.region(), params, dry_run=True)
    assert dry.applied and store.all_objects() == before  # nothing changed
    real = store.apply(evs[3], scene.region(), params)
    assert real.applied  # the dry run did not mark the session as applied
    assert sorted(a.object_id for a in dry.adds) == sorted(a.object_id for a in real.adds)
    assert dry.deletes == real.deletes and dry.keeps == real.keeps
    assert real.deletes  # the fourth miss deletes the two removed posts
    assert store.all_objects() != before
