"""Faults with real processes (issue 17, item 3): ``hdmap serve`` and ``hdmap worker``
(Celery prefork) on PostGIS + Redis + S3 (moto's server), each of them ours to break --
our own PostgreSQL cluster and our own ``redis-server`` (AOF on) on free ports, and an HTTP
fault proxy between the workers and S3 -- never the shared services on 5432 and 6379.

* a pool child SIGKILLed while its job is ``perceiving``, and while it is ``mapping``: after
  a new worker starts, the job succeeds and its session is applied exactly once;
* Redis restarted while jobs run: every job still ends ``succeeded``;
* PostgreSQL restarted while jobs run: the retries succeed;
* S3 answering 500s, or stalling: retried, then the job fails with ``infra.storage``;
* a bundle that kills every worker that touches it: stopped after its attempt limit
  (``job.attempts_exhausted``) while the other jobs succeed.

Perception is the simulator's oracle (``tests.reliability.plugins:faulty_oracle``) on short
simulated drives, slowed where a test must catch a job in ``perceiving``.
"""

from __future__ import annotations

import os
import shutil
import signal
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
from sqlalchemy import text

from hdmap.lab.sim.session import SimOptions
from hdmap.lab.sim.truth import map_objects
from hdmap.lab.sim.world import WorldSpec
from hdmap.lab.sim.write import simulate
from hdmap.store.open import open_store
from hdmap.store.postgis import make_engine
from tests.integration.stack import Stack, fresh_pg, moto_server, stack
from tests.reliability.procs import (
    FaultProxy,
    OwnPostgres,
    OwnRedis,
    children,
    own_postgres,
    own_redis,
    wait_children,
)

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]

SESSIONS = 10
# which simulated session each test takes (a session is applied once, so each has its own)
REDIS, PG, S3_ERROR, S3_STALL, POISON, GOOD, MID_MAPPING, MID_PERCEPTION = (
    (0, 1), (2, 3), 4, 5, 6, 7, 8, 9)
SLOW = (0, 1, 2, 3, MID_PERCEPTION)  # perception takes DELAY_S more for these
DELAY_S = 3.0


@dataclass
class Rig:
    s: Stack
    pg: OwnPostgres
    redis: OwnRedis
    proxy: FaultProxy
    map_url: str
    zips: list[Path]
    sids: list[str]

    def upload(self, i: int) -> str:
        import hashlib

        z, sid = self.zips[i], self.sids[i]
        key = self.s.key("device", "phone-f")
        r = httpx.post(f"{self.s.url}/v1/bundles",
                       params={"session_id": sid,
                               "sha256": hashlib.sha256(z.read_bytes()).hexdigest()},
                       content=z.read_bytes(), headers={"Authorization": f"Bearer {key}"},
                       timeout=60)
        assert r.status_code == 201, r.text
        return str(r.json()["job_id"])

    def worker(self) -> Any:
        """The running worker (one; started when none runs)."""
        live = [p for p in self.s.workers if p.poll() is None]
        if live:
            return live[0]
        w = self.s.start_worker()
        wait_children(w.pid, 1)
        return w

    def applied(self, i: int) -> tuple[int, int]:
        """(map_revisions rows, session_evidence rows) of session ``i``."""
        with make_engine(self.map_url).connect() as c:
            rev = c.execute(text("SELECT count(*) FROM map_revisions WHERE session_id = :s"),
                            {"s": self.sids[i]}).scalar_one()
            ev = c.execute(text("SELECT count(*) FROM session_evidence WHERE session_id = :s"),
                           {"s": self.sids[i]}).scalar_one()
        return int(rev), int(ev)

    def succeeded(self, job_id: str, i: int, timeout_s: float = 150.0) -> dict[str, Any]:
        job = self.s.wait_job(job_id, timeout_s=timeout_s)
        # the job's error first: pytest cuts a long message short
        assert job["state"] == "succeeded", (job.get("error"), self.s.logs()[-6000:])
        assert self.applied(i) == (1, 1)  # exactly once
        return job

    def wait_state(self, job_id: str, states: tuple[str, ...], timeout_s: float = 90.0,
                   claimed: bool = False) -> None:
        """Poll the service database (faster than the API) until the job is in ``states``
        (and held by a task, with ``claimed``)."""
        deadline = time.monotonic() + timeout_s
        eng = make_engine(self.map_url)
        while time.monotonic() < deadline:
            with eng.connect() as c:
                row = c.execute(text("SELECT state, claimed_by FROM jobs WHERE job_id = :j"),
                                {"j": job_id}).one()
            if row.state in states and (row.claimed_by is not None or not claimed):
                return
            if row.state in ("succeeded", "failed", "cancelled"):
                raise AssertionError(f"job {job_id} ended {row.state} before {states}")
            time.sleep(0.01)
        raise TimeoutError(f"job {job_id} not in {states} after {timeout_s} s: {self.s.logs()}")


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    root = tmp_path_factory.mktemp("faults")
    res = simulate(root / "sim", SimOptions(sessions=SESSIONS, seed=11, fps=5.0,
                                            duration_s=6.0, render=False, train_every=0),
                   WorldSpec(seed=11))
    zips = [Path(shutil.make_archive(str(root / s.session_id), "zip", res.bundle(s)))
            for s in res.sessions]
    sids = [s.session_id for s in res.sessions]
    with own_postgres() as pg, own_redis() as redis, moto_server() as s3, \
            fresh_pg(pg.admin_url) as map_url:
        open_store(map_url).import_objects(map_objects(root / "sim" / "truth" /
                                                       "hdmap_before.geojson"))
        proxy = FaultProxy(int(s3.rsplit(":", 1)[1]))
        env = {"HDMAP_MAP_URL": map_url, "HDMAP_REDIS_URL": redis.url,
               "HDMAP_S3_ENDPOINT_URL": s3, "HDMAP_S3_BUCKET": "hdmap-faults",
               "AWS_ACCESS_KEY_ID": "test", "AWS_SECRET_ACCESS_KEY": "test",
               "HDMAP_PERCEPTION": "tests.reliability.plugins:faulty_oracle",
               "HDMAP_SIM_DIR": str(root / "sim"),
               "HDMAP_TEST_SLOW_SESSIONS": ",".join(sids[i] for i in SLOW),
               "HDMAP_TEST_PERCEPTION_DELAY_S": str(DELAY_S),
               "HDMAP_TEST_POISON_SESSIONS": sids[POISON],
               # outages: Celery retries once (after 1 s); each S3 call 2 attempts of at
               # most 3 s (so a stalled S3 gives up in seconds, not minutes)
               "HDMAP_TASK_INFRA_RETRIES": "1", "HDMAP_TASK_RETRY_MAX_DELAY_S": "2",
               "HDMAP_S3_TIMEOUT_S": "3", "HDMAP_S3_RETRIES": "2"}
        try:
            with stack(root / "svc", env, workers=0) as s:
                # the API talks to S3 directly; the workers through the fault proxy
                s.env["HDMAP_S3_ENDPOINT_URL"] = proxy.url
                r = Rig(s, pg, redis, proxy, map_url, zips, sids)
                r.worker()
                yield r
        finally:
            proxy.close()


def test_redis_restarted_during_a_run_loses_no_job(rig: Rig) -> None:
    rig.worker()
    jobs = [rig.upload(i) for i in REDIS]
    rig.wait_state(jobs[0], ("perceiving",), claimed=True)
    rig.redis.restart(down_s=2.0)
    for job_id, i in zip(jobs, REDIS, strict=True):
        rig.succeeded(job_id, i)


def test_postgres_restarted_during_a_run_the_retries_succeed(rig: Rig) -> None:
    rig.worker()
    jobs = [rig.upload(i) for i in PG]
    rig.wait_state(jobs[0], ("perceiving",), claimed=True)
    rig.pg.ctl("stop")
    time.sleep(3.0)  # heartbeats, the reaper and the API's reads fail meanwhile
    rig.pg.ctl("start")
    for job_id, i in zip(jobs, PG, strict=True):
        rig.succeeded(job_id, i)
    assert httpx.get(rig.s.url + "/readyz").status_code == 200  # the API reconnected too


@pytest.mark.parametrize("mode", ["error", "stall"])
def test_s3_failing_is_retried_then_the_job_fails_with_its_code(rig: Rig, mode: str) -> None:
    rig.worker()
    i = S3_ERROR if mode == "error" else S3_STALL
    before = dict(rig.proxy.requests)
    rig.proxy.mode = mode  # type: ignore[assignment]
    try:
        job_id = rig.upload(i)  # stored by the API, which talks to S3 directly
        job = rig.s.wait_job(job_id, timeout_s=150)
    finally:
        rig.proxy.mode = "pass"
    assert job["state"] == "failed", job
    assert job["error"]["code"] == "infra.storage", job
    assert "retry the job" in job["error"]["message"]
    # the task ran twice (first + 1 retry), each after botocore's own 2 attempts
    assert rig.proxy.requests[mode] - before[mode] >= 4
    assert rig.applied(i) == (0, 0)
    # the outage over, an operator's retry succeeds
    with rig.s.client() as c:
        assert c.post(f"/jobs/{job_id}/retry").status_code == 200
    rig.succeeded(job_id, i)


def test_a_bundle_that_kills_every_worker_is_stopped_the_others_go_on(rig: Rig) -> None:
    rig.worker()
    bad, good = rig.upload(POISON), rig.upload(GOOD)
    job = rig.s.wait_job(bad, timeout_s=150)
    assert job["state"] == "failed", (job, rig.s.logs())
    assert job["error"]["code"] == "job.attempts_exhausted"
    assert job["timings"]["attempts"]["perception"] == 4  # 3 allowed, the 4th refused
    rig.succeeded(good, GOOD)
    assert rig.applied(POISON) == (0, 0)


def test_pool_child_killed_mid_mapping_applies_the_session_once(rig: Rig) -> None:
    """The pool child dies while the job is claimed in ``mapping`` (before or after the
    apply committed: either way the session is applied once). The worker's main process
    forks a new child and Celery redelivers the task (late acks, reject on worker lost)."""
    w = rig.worker()
    job_id = rig.upload(MID_MAPPING)
    rig.wait_state(job_id, ("mapping",), claimed=True)
    os.kill(children(w.pid)[0], signal.SIGKILL)
    job = rig.succeeded(job_id, MID_MAPPING)
    assert job["timings"]["attempts"]["mapping"] >= 2


def test_worker_killed_mid_perception_a_new_worker_finishes_the_job(rig: Rig) -> None:
    """The pool child and its worker SIGKILLed while ``perceiving``; a new worker starts:
    the reaper re-queues the silent job and the new worker runs it to the end."""
    w = rig.worker()
    job_id = rig.upload(MID_PERCEPTION)
    rig.wait_state(job_id, ("perceiving",), claimed=True)
    time.sleep(DELAY_S / 3)  # in the middle of it
    os.killpg(w.pid, signal.SIGKILL)  # the pool child and the main process
    w.wait(timeout=10)
    assert rig.applied(MID_PERCEPTION) == (0, 0)
    rig.worker()  # the restart
    job = rig.succeeded(job_id, MID_PERCEPTION)
    assert job["timings"]["attempts"]["perception"] == 2  # the killed try, then the new one
