"""Concurrency: 8 sessions over one area applied by 4 parallel processes end in the same map
as applying them one by one; a session applied twice (a retried job) counts once."""

from __future__ import annotations

import multiprocessing as mp
from pathlib import Path

import pytest

from hdmap.mapping.types import Params
from hdmap.store.open import open_store
from tests.integration import scene
from tests.integration.conftest import empty_pg
from tests.integration.test_store_contract import _state

_BARRIER: object = None


def _init(barrier: object) -> None:
    global _BARRIER
    _BARRIER = barrier


def _apply(args: tuple[str, list[int]]) -> list[bool]:
    """One worker: open the store, wait for the others, then apply its sessions."""
    url, which = args
    store = open_store(url)
    evs = scene.sessions()
    _BARRIER.wait()  # type: ignore[attr-defined]  # start together: the applies overlap
    return [store.apply(evs[i], scene.region(), Params()).applied for i in which]


@pytest.mark.parametrize("backend", ["sqlite", "postgis"])
def test_parallel_workers_lose_no_update(backend: str, tmp_path: Path,
                                         request: pytest.FixtureRequest) -> None:
    if backend == "sqlite":
        url, ref_url = str(tmp_path / "par.sqlite"), str(tmp_path / "seq.sqlite")
    else:
        url = request.getfixturevalue("pg_url")
        empty_pg(url)
        ref_url = "memory"
    open_store(url).import_objects(scene.survey())
    # session 5 is in two workers' lists: the retried job
    plan = [(url, [0, 4, 5]), (url, [1, 5]), (url, [2, 6]), (url, [3, 7])]
    ctx = mp.get_context("spawn")
    with ctx.Manager() as manager:
        barrier = manager.Barrier(4)
        with ctx.Pool(4, initializer=_init, initargs=(barrier,)) as pool:
            applied = pool.map(_apply, plan, chunksize=1)
    assert sum(sum(a) for a in applied) == 8  # one of the two applications of 5 was a no-op
    ref = open_store(ref_url)
    ref.import_objects(scene.survey())
    for ev in scene.sessions():
        ref.apply(ev, scene.region(), Params())
    got = open_store(url).all_objects()
    assert _state(got) == _state(ref.all_objects())
    assert {o.object_id for o in got if o.status == "deleted"} == scene.REMOVED
    assert max(o.support for o in got) == 8
