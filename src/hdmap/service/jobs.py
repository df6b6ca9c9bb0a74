"""Jobs: the source of truth for what happens to an uploaded session (Celery carries ids).

States: ``queued -> validating -> perceiving -> mapping -> succeeded``, or ``failed`` (with
a stable code, a message and the problems) or ``cancelled``. Two phases, each a Celery task
on its own queue: *perception* (validating, perceiving) and *mapping*. A task **claims** its
phase (``claimed_by`` = its Celery task id, ``heartbeat_at`` refreshed while it runs); a
claim is granted when nobody holds the phase, when the holder is the same task (Celery
redelivered it after its worker died) or when the holder has gone silent for
``job_stale_s``. Each claim counts an attempt of that phase: past ``job_max_attempts`` the
job fails with ``job.attempts_exhausted`` (a bundle that keeps killing workers stops).
The reaper re-queues silent jobs and resends jobs whose message never arrived.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import Connection, Engine, func, insert, select, update

from hdmap.config import Settings
from hdmap.errors import RequestError
from hdmap.service.db import now, transaction
from hdmap.service.job import PHASE_STATES, RUNNING, STATES, TERMINAL, WAITING, Job, Phase
from hdmap.store.schema import metadata

_T = metadata.tables["jobs"]


class JobStore:
    def __init__(self, engine: Engine, settings: Settings) -> None:
        self.engine, self.s = engine, settings

    # -- reads
    def get(self, job_id: str) -> Job | None:
        row = transaction(self.engine, lambda c: c.execute(
            select(_T).where(_T.c.job_id == job_id)).first())
        return None if row is None else Job.from_row(row)

    def for_session(self, session_id: str) -> Job | None:
        row = transaction(self.engine, lambda c: c.execute(
            select(_T).where(_T.c.session_id == session_id)).first())
        return None if row is None else Job.from_row(row)

    def page(self, device_id: str | None = None, state: str | None = None,
             limit: int = 50, offset: int = 0) -> tuple[list[Job], int]:
        q = select(_T)
        n = select(func.count()).select_from(_T)
        if device_id is not None:
            q, n = q.where(_T.c.device_id == device_id), n.where(_T.c.device_id == device_id)
        if state is not None:
            q, n = q.where(_T.c.state == state), n.where(_T.c.state == state)
        q = q.order_by(_T.c.created_at.desc(), _T.c.job_id).limit(limit).offset(offset)

        def run(c: Connection) -> tuple[list[Job], int]:
            return [Job.from_row(r) for r in c.execute(q)], int(c.execute(n).scalar_one())

        return transaction(self.engine, run)

    # -- creation (inside the ingest transaction)
    @staticmethod
    def insert(conn: Connection, session_id: str, device_id: str) -> str:
        job_id = "job_" + uuid.uuid4().hex[:20]
        t = now()
        conn.execute(insert(_T).values(
            job_id=job_id, session_id=session_id, device_id=device_id, state="queued",
            stage=None, progress=0.0, attempts=0, timings={}, counts={}, created_at=t,
            updated_at=t))
        return job_id

    # -- the worker side
    def claim(self, job_id: str, phase: Phase, claimer: str) -> Job | None:
        """Take ``phase`` of the job for ``claimer`` (a Celery task id), or None when there
        is nothing to do (finished, cancelled, another live task holds it, another phase)."""
        def run(c: Connection) -> Job | None:
            row = c.execute(select(_T).where(_T.c.job_id == job_id).with_for_update()).first()
            if row is None:
                return None
            job = Job.from_row(row)
            if job.state not in PHASE_STATES[phase]:
                return None
            t = now()
            held = job.claimed_by is not None and job.claimed_by != claimer
            fresh = job.heartbeat_at is not None and (
                t - job.heartbeat_at).total_seconds() < self.s.job_stale_s
            if held and fresh:
                return None
            attempts = job.attempts + 1
            timings = dict(job.timings)
            tries = dict(timings.get("attempts", {}))
            tries[phase] = int(tries.get(phase, 0)) + 1
            timings["attempts"] = tries
            if attempts > self.s.job_max_attempts:
                c.execute(update(_T).where(_T.c.job_id == job_id).values(
                    state="failed", error_code="job.attempts_exhausted",
                    error_message=f"{phase} was started {attempts - 1} times and never "
                    "finished: the bundle kills or hangs the workers; it was stopped so the "
                    "other jobs go on", claimed_by=None, updated_at=t, finished_at=t,
                    timings=timings))
                return None
            state = "validating" if phase == "perception" else "mapping"
            stage = "validating" if phase == "perception" else "mapping"
            timings[stage] = {"started_at": t.isoformat()}
            c.execute(update(_T).where(_T.c.job_id == job_id).values(
                state=state, stage=stage, progress=0.0, attempts=attempts, claimed_by=claimer,
                heartbeat_at=t, updated_at=t, timings=timings, error_code=None,
                error_message=None, problems=None))
            return self._get(c, job_id)

        return transaction(self.engine, run)

    def heartbeat(self, job_id: str, claimer: str, progress: float | None = None) -> str:
        """Refresh the claim; returns the job's state (``cancelled``: stop), or ``lost`` when
        another task holds the job now."""
        def run(c: Connection) -> str:
            row = c.execute(select(_T.c.state, _T.c.claimed_by).where(
                _T.c.job_id == job_id)).first()
            if row is None:
                return "lost"
            if row.state == "cancelled":
                return "cancelled"
            if row.claimed_by != claimer:
                return "lost"
            values: dict[str, Any] = {"heartbeat_at": now(), "updated_at": now()}
            if progress is not None:
                values["progress"] = float(progress)
            c.execute(update(_T).where(_T.c.job_id == job_id).values(**values))
            return str(row.state)

        return transaction(self.engine, run)

    def enter_stage(self, job_id: str, claimer: str, state: str) -> bool:
        """Move a claimed job to ``state`` (a stage of its phase); False if the claim is gone
        or the job was cancelled."""
        def run(c: Connection) -> bool:
            job = self._held(c, job_id, claimer)
            if job is None:
                return False
            t = now()
            timings = _close_stage(dict(job.timings), job.stage, t)
            timings[state] = {"started_at": t.isoformat()}
            c.execute(update(_T).where(_T.c.job_id == job_id).values(
                state=state, stage=state, progress=0.0, heartbeat_at=t, updated_at=t,
                timings=timings))
            return True

        return transaction(self.engine, run)

    def to_mapping(self, job_id: str, claimer: str, counts: dict[str, Any],
                   pipeline_s: dict[str, float]) -> bool:
        """Perception done: the job waits for a mapping task (its own attempts count)."""
        def run(c: Connection) -> bool:
            job = self._held(c, job_id, claimer)
            if job is None:
                return False
            t = now()
            timings = _close_stage(dict(job.timings), job.stage, t)
            timings["pipeline_s"] = {**timings.get("pipeline_s", {}), **pipeline_s}
            c.execute(update(_T).where(_T.c.job_id == job_id).values(
                state="mapping", stage="mapping", progress=0.0, attempts=0, claimed_by=None,
                heartbeat_at=None, published_at=None, updated_at=t, timings=timings,
                counts={**job.counts, **counts}))
            return True

        return transaction(self.engine, run)

    def succeed(self, job_id: str, claimer: str, result: dict[str, Any],
                counts: dict[str, Any], pipeline_s: dict[str, float]) -> bool:
        def run(c: Connection) -> bool:
            job = self._held(c, job_id, claimer)
            if job is None:
                return False
            t = now()
            timings = _close_stage(dict(job.timings), job.stage, t)
            timings["pipeline_s"] = {**timings.get("pipeline_s", {}), **pipeline_s}
            timings["total_s"] = round((t - job.created_at).total_seconds(), 3)
            c.execute(update(_T).where(_T.c.job_id == job_id).values(
                state="succeeded", stage=None, progress=1.0, result=result,
                counts={**job.counts, **counts}, timings=timings, updated_at=t,
                finished_at=t, claimed_by=None))
            return True

        return transaction(self.engine, run)

    def fail(self, job_id: str, claimer: str | None, code: str, message: str,
             problems: list[dict[str, object]] | None = None) -> bool:
        """Record the user's (or a non-retryable) failure; ``claimer`` None: whoever holds it."""
        def run(c: Connection) -> bool:
            job = self._get(c, job_id, lock=True)
            if job is None or job.state in TERMINAL or (
                    claimer is not None and job.claimed_by != claimer):
                return False
            t = now()
            c.execute(update(_T).where(_T.c.job_id == job_id).values(
                state="failed", error_code=code, error_message=message[:2000],
                problems=(problems or [])[:200], updated_at=t, finished_at=t,
                timings=_close_stage(dict(job.timings), job.stage, t), claimed_by=None))
            return True

        return transaction(self.engine, run)

    def release(self, job_id: str, claimer: str) -> None:
        """Our own outage interrupted the phase: give it back (the attempt does not count);
        Celery retries the task with backoff."""
        def run(c: Connection) -> None:
            job = self._held(c, job_id, claimer)
            if job is None:
                return
            c.execute(update(_T).where(_T.c.job_id == job_id).values(
                state=WAITING[job.phase], claimed_by=None, heartbeat_at=None,
                attempts=max(0, job.attempts - 1), updated_at=now()))

        transaction(self.engine, run)

    # -- operators
    def cancel(self, job_id: str) -> Job:
        def run(c: Connection) -> Job:
            job = self._get(c, job_id, lock=True)
            if job is None:
                raise RequestError(404, "job.not_found", f"no job {job_id}")
            if job.state in TERMINAL:
                raise RequestError(409, "job.finished", f"job {job_id} is {job.state} "
                                   "already; only a queued or running job can be cancelled")
            t = now()
            c.execute(update(_T).where(_T.c.job_id == job_id).values(
                state="cancelled", updated_at=t, finished_at=t, error_code="job.cancelled",
                error_message="cancelled by an operator"))
            return self._require(c, job_id)

        return transaction(self.engine, run)

    def retry(self, job_id: str, phase: Phase = "perception") -> Job:
        """Run a failed or cancelled job again: from perception, or only its mapping (the
        stored perception output is reused)."""
        def run(c: Connection) -> Job:
            job = self._get(c, job_id, lock=True)
            if job is None:
                raise RequestError(404, "job.not_found", f"no job {job_id}")
            if job.state not in ("failed", "cancelled"):
                raise RequestError(409, "job.not_retryable", f"job {job_id} is {job.state}; "
                                   "only a failed or cancelled job can be retried")
            c.execute(update(_T).where(_T.c.job_id == job_id).values(
                state=WAITING[phase], stage=None, progress=0.0, attempts=0, claimed_by=None,
                heartbeat_at=None, published_at=None, error_code=None, error_message=None,
                problems=None, finished_at=None, updated_at=now()))
            return self._require(c, job_id)

        return transaction(self.engine, run)

    def mark_published(self, job_id: str) -> None:
        transaction(self.engine, lambda c: c.execute(update(_T).where(
            _T.c.job_id == job_id).values(published_at=now())))

    def reap(self, publish: Callable[[str, Phase], None]) -> dict[str, int]:
        """Re-queue jobs whose worker went silent (or stop them past their attempts), and
        resend jobs waiting without a message in flight. Returns what it did."""
        t = now()
        stale = t - timedelta(seconds=self.s.job_stale_s)
        grace = t - timedelta(seconds=self.s.job_publish_grace_s)
        # a job not yet marked published may be being published right now (after the commit
        # that queued it): leave it a moment, or every reaper round sends a duplicate
        unpublished = t - timedelta(seconds=min(10.0, self.s.job_publish_grace_s))

        def run(c: Connection) -> tuple[dict[str, int], list[tuple[str, Phase]]]:
            done = {"requeued": 0, "stopped": 0, "resent": 0}
            todo: list[tuple[str, Phase]] = []
            rows = c.execute(select(_T).where(
                _T.c.state.in_(RUNNING), _T.c.claimed_by.is_not(None),
                _T.c.heartbeat_at < stale).with_for_update()).all()
            for r in rows:
                job = Job.from_row(r)
                if job.attempts >= self.s.job_max_attempts:
                    c.execute(update(_T).where(_T.c.job_id == job.job_id).values(
                        state="failed", error_code="job.attempts_exhausted",
                        error_message=f"{job.phase} was started {job.attempts} times and its "
                        "worker went silent each time; the job was stopped",
                        claimed_by=None, updated_at=t, finished_at=t))
                    done["stopped"] += 1
                    continue
                c.execute(update(_T).where(_T.c.job_id == job.job_id).values(
                    state=WAITING[job.phase], claimed_by=None, heartbeat_at=None,
                    published_at=None, updated_at=t))
                done["requeued"] += 1
                todo.append((job.job_id, job.phase))  # sent in this round
            waiting = c.execute(select(_T.c.job_id, _T.c.state).where(
                ((_T.c.state == "queued") | ((_T.c.state == "mapping")
                                             & _T.c.claimed_by.is_(None))),
                ((_T.c.published_at.is_(None) & (_T.c.updated_at < unpublished))
                 | (_T.c.published_at < grace)))).all()
            todo += [(w.job_id, "mapping" if w.state == "mapping" else "perception")
                     for w in waiting if w.job_id not in {j for j, _ in todo}]
            return done, todo

        done, todo = transaction(self.engine, run)
        for job_id, phase in todo:
            publish(job_id, phase)
            done["resent"] += 1
        return done

    def counts_by_state(self) -> dict[str, int]:
        rows = transaction(self.engine, lambda c: c.execute(
            select(_T.c.state, func.count()).group_by(_T.c.state)).all())
        return {s: 0 for s in STATES} | {str(r[0]): int(r[1]) for r in rows}

    # -- helpers
    @staticmethod
    def _get(c: Connection, job_id: str, lock: bool = False) -> Job | None:
        q = select(_T).where(_T.c.job_id == job_id)
        row = c.execute(q.with_for_update() if lock else q).first()
        return None if row is None else Job.from_row(row)

    @classmethod
    def _held(cls, c: Connection, job_id: str, claimer: str) -> Job | None:
        """The job, locked, if ``claimer`` still holds it and it has not ended."""
        job = cls._get(c, job_id, lock=True)
        if job is None or job.claimed_by != claimer or job.state in TERMINAL:
            return None
        return job

    def _require(self, c: Connection, job_id: str) -> Job:
        job = self._get(c, job_id)
        assert job is not None
        return job


def _close_stage(timings: dict[str, Any], stage: str | None, t: datetime) -> dict[str, Any]:
    if stage and isinstance(timings.get(stage), dict) and "started_at" in timings[stage]:
        entry = dict(timings[stage])
        started = datetime.fromisoformat(entry["started_at"])
        entry["ended_at"] = t.isoformat()
        entry["seconds"] = round((t - started).total_seconds(), 3)
        timings[stage] = entry
    return timings
