"""Many mapping workers on one map store, as processes (the lab side of issue 29 item 2):
sessions moved to other places, worker processes that apply them with
:func:`hdmap.pipeline.run.map_perceived` (what the ``mapping`` task runs), and the map's state
to compare. Used by ``scripts/bench_mapping_workers.py`` and the concurrency test."""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import pickle
import queue
import time
from pathlib import Path
from typing import Any

from hdmap.mapping.types import MapObject, Observation
from hdmap.pipeline.run import PerceivedSession, PipelineOptions, map_perceived
from hdmap.store.open import open_store

AREA_STEP_DEG = 0.05

# area -> sessions in recording order; each worker process (spawned: forking a parent that
# has run numpy, scikit-learn and a database pool hung) loads it, with the survey, from a
# pickle and applies one session to a scratch memory store before the clock starts
SESSIONS: dict[int, list[PerceivedSession]] = {}


def moved_session(p: PerceivedSession, area: int) -> PerceivedSession:
    """``p`` moved north by ``area`` steps, its ids prefixed: another place, the same drive."""
    if area == 0:
        return p
    dlat = area * AREA_STEP_DEG
    pre = f"a{area}-"
    pos = p.key_position_llh.copy()
    pos[:, 0] += dlat

    def obs(o: Observation) -> Observation:
        return dataclasses.replace(o, obs_id=pre + o.obs_id, session_id=pre + o.session_id,
                                   llh=(o.llh[0] + dlat, o.llh[1], o.llh[2]))

    return dataclasses.replace(p, session_id=pre + p.session_id, key_position_llh=pos,
                               observations=[obs(o) for o in p.observations])


def moved_survey(objs: list[MapObject], area: int) -> list[MapObject]:
    dlat = area * AREA_STEP_DEG
    return [dataclasses.replace(o, object_id=(f"a{area}-" if area else "") + o.object_id,
                                llh=(o.llh[0] + dlat, o.llh[1], o.llh[2])) for o in objs]


def _worker(url: str, sessions_pickle: str, work: Any, go: Any, results: Any) -> None:
    sessions, survey = pickle.loads(Path(sessions_pickle).read_bytes())
    SESSIONS.update(sessions)
    store = open_store(url)
    opts = PipelineOptions()
    warm = open_store("memory")  # first-call costs (imports, caches) before the clock
    warm.import_objects(survey)
    map_perceived(SESSIONS[0][0], warm, opts)
    results.put("ready")
    go.wait()
    applied: list[tuple[str, bool, float]] = []
    while True:
        item = work.get()
        if item is None:
            break
        area, k = item
        t0 = time.perf_counter()
        r = map_perceived(SESSIONS[area][k], store, opts)
        applied.append((r.session_id, r.applied, time.perf_counter() - t0))
    results.put(applied)


def save_sessions(path: Path, sessions: dict[int, list[PerceivedSession]],
                  survey: list[MapObject]) -> Path:
    """What the worker processes load: area -> sessions, and the survey (for a warm-up)."""
    path.write_bytes(pickle.dumps((sessions, survey)))
    return path


def _get(results: Any, procs: list[Any], timeout_s: float) -> Any:
    """The next result; a worker that died first (its error is on its stderr) stops the
    wait at once instead of after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return results.get(timeout=1.0)
        except queue.Empty:
            dead = [p.exitcode for p in procs if p.exitcode not in (None, 0)]
            if dead:
                raise RuntimeError(f"a worker process ended with {dead[0]}") from None
            if time.monotonic() > deadline:
                raise RuntimeError(f"no worker answered within {timeout_s:g} s") from None


def run(url: str, sessions_pickle: Path, plan: list[list[tuple[int, int]]],
        per_queue: int = 1) -> dict[str, Any]:
    """One queue of (area, index) per list of ``plan``, ``per_queue`` worker processes on
    each; the clock starts once every worker has loaded the sessions (``save_sessions``),
    opened the store and warmed up. Returns the wall time and each apply (session id,
    applied, seconds)."""
    ctx = mp.get_context("spawn")
    results, go = ctx.Queue(), ctx.Event()
    procs, queues = [], []  # the queues are kept: a child unpickles them after start()
    for items in plan:
        q = ctx.Queue()
        queues.append(q)
        for it in items:
            q.put(it)
        for _ in range(per_queue):
            q.put(None)
            procs.append(ctx.Process(target=_worker, args=(url, str(sessions_pickle), q, go,
                                                            results)))
    try:
        for p in procs:
            p.start()
        for _ in procs:
            if _get(results, procs, 600) != "ready":
                raise RuntimeError("a worker process did not start")
        t0 = time.perf_counter()
        go.set()
        applied = [a for _ in procs for a in _get(results, procs, 3600)]
        wall = time.perf_counter() - t0
        for p in procs:
            p.join(timeout=60)
            if p.exitcode != 0:
                raise RuntimeError(f"a worker process ended with {p.exitcode}")
    finally:  # none is left behind, whatever went wrong
        for p in procs:
            if p.is_alive():
                p.terminate()
                p.join(timeout=10)
    return {"wall_s": wall, "applied": applied}


def state(store: Any) -> dict[str, Any]:
    """The map object for object (id, class, status, position to 1e-9 degrees and 1 mm,
    support, misses) and the sessions of its revisions, sorted."""
    objs = sorted(store.all_objects(), key=lambda o: o.object_id)
    rows = [(o.object_id, o.cls, o.status, round(o.llh[0], 9), round(o.llh[1], 9),
             round(o.llh[2], 3), o.support, o.misses) for o in objs]
    return {"objects": rows, "revisions": sorted(r.session_id for r in store.revisions())}
