"""The reaper's resends, on the embedded service database (a real SQLite file): a job that
was just queued (its publish may be in flight) is not sent again; one left unpublished for
10 s is; a job whose worker went silent is re-queued and sent in the same round; a job
published within the grace is left alone. (Found by the load benchmark: every job that a
reaper round caught between its commit and its publish was delivered twice.)"""

from __future__ import annotations

from datetime import timedelta
from pathlib import Path

from sqlalchemy import update

from hdmap.config import Settings
from hdmap.service.db import now, open_engine, transaction
from hdmap.service.jobs import JobStore, Phase
from hdmap.store.schema import metadata

_T = metadata.tables["jobs"]


def store(tmp_path: Path) -> JobStore:
    engine = open_engine(f"sqlite:///{tmp_path / 'service.sqlite'}")
    return JobStore(engine, Settings.model_validate({
        "data_dir": tmp_path, "job_stale_s": 8, "job_publish_grace_s": 60}))


def add(jobs: JobStore, sid: str, **values: object) -> str:
    job_id = transaction(jobs.engine, lambda c: JobStore.insert(c, sid, "dev"))
    if values:
        transaction(jobs.engine, lambda c: c.execute(
            update(_T).where(_T.c.job_id == job_id).values(**values)))
    return job_id


def test_reaper_resends_only_what_needs_it(tmp_path: Path) -> None:
    jobs = store(tmp_path)
    t = now()
    fresh = add(jobs, "s-fresh")  # just queued: its publish may be in flight
    lost = add(jobs, "s-lost", updated_at=t - timedelta(seconds=11))  # never published
    sent = add(jobs, "s-sent", published_at=t - timedelta(seconds=30))  # within the grace
    old = add(jobs, "s-old", published_at=t - timedelta(seconds=61))  # its message lost
    silent = add(jobs, "s-silent", state="perceiving", claimed_by="task-1", attempts=1,
                 heartbeat_at=t - timedelta(seconds=9), published_at=t)
    mapping = add(jobs, "s-map", state="mapping", claimed_by=None,
                  updated_at=t - timedelta(seconds=11))  # perception done, map never sent
    got: list[tuple[str, Phase]] = []
    done = jobs.reap(lambda j, p: got.append((j, p)))
    assert sorted(got) == sorted([(lost, "perception"), (old, "perception"),
                                  (silent, "perception"), (mapping, "mapping")])
    assert fresh not in {j for j, _ in got} and sent not in {j for j, _ in got}
    assert done == {"requeued": 1, "stopped": 0, "resent": 4}
    job = jobs.get(silent)
    assert job is not None and job.state == "queued" and job.claimed_by is None
    # the next round: the re-queued job is not sent twice (its publish is marked by the queue
    # in the service; here nothing marks it, so it waits its 10 s like any unpublished job)
    again: list[tuple[str, Phase]] = []
    jobs.reap(lambda j, p: again.append((j, p)))
    assert silent not in {j for j, _ in again}
