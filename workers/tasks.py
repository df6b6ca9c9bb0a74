"""Task shells: a job id in, :func:`hdmap.service.process.run_phase`, nothing else. Each
worker process builds its :class:`~hdmap.service.context.AppContext` (stores, blobs, models)
once, on its first task. Only ``InfraError`` (ours: database, broker, storage) is retried,
with exponential backoff; everything else is recorded on the job by ``run_phase``."""

from __future__ import annotations

import logging
import os
from typing import Any

from celery import shared_task
from celery.exceptions import SoftTimeLimitExceeded

from hdmap.config import load_settings
from hdmap.errors import InfraError
from hdmap.service.context import AppContext
from hdmap.service.job import Phase
from hdmap.service.process import run_phase

log = logging.getLogger("hdmap.tasks")
_ctx: AppContext | None = None
_ctx_pid: int | None = None


def context() -> AppContext:
    """This process's context, built on its first task. A pool child forked from a parent
    that built one builds its own (it must not share the parent's connections)."""
    global _ctx, _ctx_pid
    if _ctx is None or _ctx_pid != os.getpid():
        _ctx = AppContext(load_settings())
        _ctx_pid = os.getpid()
    return _ctx


def _run(task: Any, job_id: str, phase: Phase) -> str:
    ctx = context()
    claimer = str(task.request.id or job_id)
    try:
        # SoftTimeLimitExceeded is an Exception: run_phase must know it, or its catch-all
        # would record the timeout as a bug of ours (internal.error)
        outcome = run_phase(ctx, job_id, phase, claimer, timeouts=(SoftTimeLimitExceeded,))
    except InfraError as exc:
        tries, limit = int(task.request.retries), ctx.settings.task_infra_retries
        if tries >= limit:  # the outage outlasted every retry: fail with its code
            log.error("job %s %s: %s; failed after %s retries", job_id, phase, exc, tries)
            ctx.jobs.fail(job_id, None, exc.code, f"{phase} failed {tries + 1} times on an "
                          f"outage of ours ({exc}); retry the job when it is over")
            return f"failed ({exc.code})"
        delay = min(2.0 ** tries, ctx.settings.task_retry_max_delay_s)
        log.warning("job %s %s: %s; retrying in %s s", job_id, phase, exc, delay)
        raise task.retry(exc=exc, countdown=delay, max_retries=limit) from exc
    log.info("job %s %s: %s", job_id, phase, outcome)
    return outcome


@shared_task(name="hdmap.perceive", bind=True)
def perceive(self: Any, job_id: str) -> str:
    """Perception phase of a job (queue ``perception``)."""
    return _run(self, job_id, "perception")


@shared_task(name="hdmap.map", bind=True)
def map_job(self: Any, job_id: str) -> str:
    """Mapping phase of a job (queue ``mapping``)."""
    return _run(self, job_id, "mapping")


@shared_task(name="hdmap.refit")
def refit(force: bool = False) -> str:
    """The incremental apply's refit (queue ``mapping``; hdmap.service.refit): sent after
    every ``HDMAP_REFIT_EVERY`` applies, or by beat every ``HDMAP_REFIT_INTERVAL_S``
    (``force``)."""
    from hdmap.service.refit import refit_store

    r = refit_store(context(), force)
    out = "not due" if r is None else f"change {r.change:.4g}, replayed {r.replayed}"
    log.info("refit: %s", out)
    return out


def _start_reaper(**_: Any) -> None:
    """The worker's main process runs the reaper too (one per worker node is plenty)."""
    from hdmap.service.reaper import start_reaper

    start_reaper(AppContext(load_settings()))  # its own: pool children never inherit it


def _die_with_main_process(**_: Any) -> None:
    """A pool child exits when the worker's main process dies, however it dies (an orphan
    would go on taking tasks from the broker)."""
    import signal

    from hdmap.service.lifeline import guard

    guard(os.getppid(), signal.SIGKILL)


from celery.signals import worker_process_init, worker_ready  # noqa: E402

worker_ready.connect(_start_reaper, weak=False)
worker_process_init.connect(_die_with_main_process, weak=False)
