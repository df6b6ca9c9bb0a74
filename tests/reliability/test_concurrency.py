"""Concurrency (issue 17, item 4): many sessions over one area, uploaded at once to
``hdmap serve`` and run by 4 ``hdmap worker`` processes on PostGIS, end in the same map as
the same sessions processed one by one (the application layer in this process, in
recording order, against a second database). Compared: every map object (id, class,
position to 1e-9 degree and metre, status, support, misses, first and last seen, the
sessions that saw and missed it) and every candidate; one revision per session."""

from __future__ import annotations

import hashlib
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from sqlalchemy import text

from hdmap.bundle.validate import read_session
from hdmap.config import Settings
from hdmap.lab.sim.session import SimOptions
from hdmap.lab.sim.truth import map_objects
from hdmap.lab.sim.world import WorldSpec
from hdmap.lab.sim.write import simulate
from hdmap.pipeline.run import map_perceived, perceive_session
from hdmap.service.context import AppContext
from hdmap.store.open import open_store
from hdmap.store.postgis import make_engine
from tests.integration.conftest import ADMIN_URL
from tests.integration.stack import fresh_pg, stack
from tests.reliability.procs import own_redis, wait_children

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]

SESSIONS = 8
WORKERS = 4
ORACLE = "hdmap.lab.demo:oracle_perception"


@pytest.fixture(scope="module")
def drives(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("concurrency")
    # a small grid (2 x 2 streets): every drive passes the same objects, so the sessions'
    # regions overlap and the store must serialise and replay them (adds need 3 sessions)
    res = simulate(root / "sim", SimOptions(sessions=SESSIONS, seed=21, fps=4.0,
                                            duration_s=12.0, render=False, train_every=0),
                   WorldSpec(n_avenues=2, n_streets=2, block_ew_m=80.0, block_ns_m=60.0,
                             n_added=6, n_removed=6, seed=21))
    zips = [Path(shutil.make_archive(str(root / s.session_id), "zip", res.bundle(s)))
            for s in res.sessions]
    return {"root": root, "sim": root / "sim", "zips": zips,
            "survey": root / "sim" / "truth" / "hdmap_before.geojson"}


def most_at_once(jobs: list[dict[str, Any]]) -> int:
    """The most jobs running at the same moment (from each job's stage timings)."""
    from datetime import datetime

    edges = []
    for j in jobs:
        stages = [j["timings"][k] for k in ("validating", "perceiving", "mapping")
                  if isinstance(j["timings"].get(k), dict) and "ended_at" in j["timings"][k]]
        edges.append((datetime.fromisoformat(stages[0]["started_at"]), 1))
        edges.append((datetime.fromisoformat(stages[-1]["ended_at"]), -1))
    running = most = 0
    for _, step in sorted(edges):
        running += step
        most = max(most, running)
    return most


def map_state(url: str) -> dict[str, Any]:
    """The final map: objects and candidates, as comparable rows (positions rounded to
    1e-9), and revisions per session."""
    with make_engine(url).connect() as c:
        objects = [tuple(r) for r in c.execute(text(
            "SELECT object_id, cls, round(ST_Y(geom)::numeric, 9), round(ST_X(geom)::numeric, 9),"
            " round(ST_Z(geom)::numeric, 9), source, status, support, misses, first_seen_ns, "
            "last_seen_ns, (SELECT string_agg(kind || ':' || session_id, ',' ORDER BY kind, "
            "session_id) FROM object_sessions s WHERE s.object_id = m.object_id) "
            "FROM map_objects m ORDER BY object_id"))]
        candidates = [tuple(r) for r in c.execute(text(
            "SELECT obs_id, session_id, cls, round(ST_Y(geom)::numeric, 9), "
            "round(ST_X(geom)::numeric, 9), payload::text FROM candidates ORDER BY obs_id"))]
        revisions: dict[str, int] = dict(c.execute(text(
            "SELECT session_id, count(*) FROM map_revisions GROUP BY session_id")).all())
        obs = int(c.execute(text("SELECT count(*) FROM observations")).scalar_one())
    return {"objects": objects, "candidates": candidates, "revisions": revisions,
            "observations": obs}


@pytest.fixture(scope="module")
def sequential(drives: dict[str, Any], tmp_path_factory: pytest.TempPathFactory
               ) -> Iterator[dict[str, Any]]:
    """The sessions one by one, in recording order, through the application layer."""
    with fresh_pg(ADMIN_URL) as url:
        open_store(url).import_objects(map_objects(drives["survey"]))
        os.environ["HDMAP_SIM_DIR"] = str(drives["sim"])
        try:
            ctx = AppContext(Settings.model_validate({
                "map_url": url, "perception": ORACLE,
                "data_dir": tmp_path_factory.mktemp("seq")}))
            for z in drives["zips"]:  # the simulator's recording order
                s = read_session(z, ctx.read_options)
                r = map_perceived(perceive_session(s, ctx.perception, ctx.pipeline_options),
                                  ctx.map_store, ctx.pipeline_options)
                assert r.applied
        finally:
            del os.environ["HDMAP_SIM_DIR"]
        yield map_state(url)


def test_four_workers_at_once_make_the_map_of_one_by_one(
        drives: dict[str, Any], sequential: dict[str, Any], tmp_path: Path) -> None:
    with own_redis() as redis, fresh_pg(ADMIN_URL) as url:
        open_store(url).import_objects(map_objects(drives["survey"]))
        env = {"HDMAP_MAP_URL": url, "HDMAP_REDIS_URL": redis.url, "HDMAP_PERCEPTION": ORACLE,
               "HDMAP_SIM_DIR": str(drives["sim"])}
        with stack(tmp_path / "svc", env, workers=WORKERS) as s:
            for w in s.workers:
                wait_children(w.pid, 1)
            key = s.key("device", "phone-g")
            jobs = []
            with httpx.Client(base_url=s.url + "/v1", timeout=60,
                              headers={"Authorization": f"Bearer {key}"}) as c:
                for z in drives["zips"]:  # all queued before the first one ends
                    body = z.read_bytes()
                    sid = z.stem
                    r = c.post("/bundles", params={
                        "session_id": sid, "sha256": hashlib.sha256(body).hexdigest()},
                        content=body)
                    assert r.status_code == 201, r.text
                    jobs.append(r.json()["job_id"])
            done = [s.wait_job(j, timeout_s=300) for j in jobs]
            assert all(j["state"] == "succeeded" for j in done), (done, s.logs())
            assert all(j["result"]["applied"] for j in done)
            concurrent = map_state(url)
    assert most_at_once(done) >= 2  # the jobs really overlapped
    assert concurrent["revisions"] == {z.stem: 1 for z in drives["zips"]}
    assert sequential["revisions"] == concurrent["revisions"]
    assert concurrent["observations"] == sequential["observations"] > 0
    assert len(concurrent["objects"]) == len(sequential["objects"])
    assert sum(o[5] == "phone" for o in sequential["objects"]) >= 2  # the sessions added
    assert sequential["candidates"]  # and left candidates waiting for more sessions
    assert concurrent["objects"] == sequential["objects"]
    assert concurrent["candidates"] == sequential["candidates"]
