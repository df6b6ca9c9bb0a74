"""The two job phases the workers run (and ``hdmap process`` runs in one go):

* **perception** (queue ``perception``, GPU-capable): fetch the bundle, validate it fully,
  run the models, locate and cluster; the result is stored (``perceived/<session>.npz``) so
  mapping can be redone alone; then the mapping task is published.
* **mapping** (queue ``mapping``, database-bound): the map-aided correction and the atomic,
  idempotent apply (a session applied before changes nothing).

Errors are data: the user's (``BundleError``), a configuration problem (``ConfigError``) and
our own dead ends (``InternalError``) fail the job with their code; an outage
(``InfraError``) gives the phase back and is re-raised for Celery to retry with backoff.
Anything else is a bug: the job fails with ``internal.error`` and the traceback goes to the
worker's log, not to the user.
"""

from __future__ import annotations

import logging
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hdmap.bundle.validate import read_session_warned
from hdmap.errors import (
    HdmapError,
    InfraError,
    Problem,
    raise_interruption,
    warnings_payload,
)
from hdmap.pipeline.codec import decode_perceived, encode_perceived
from hdmap.pipeline.run import (
    PerceivedSession,
    ProgressFn,
    SessionResult,
    map_perceived,
    perceive_session,
    session_region,
)
from hdmap.service.context import AppContext
from hdmap.service.evidence import store_misses, store_perceived
from hdmap.service.job import Phase
from hdmap.service.refit import send_refit_if_due

log = logging.getLogger("hdmap.process")


class JobStoppedError(Exception):
    """The job was cancelled, or another task took it over: stop quietly."""


def perceived_key(session_id: str) -> str:
    return f"perceived/{session_id}.npz"


class Heartbeat:
    """Refreshes the job's claim every ``interval_s`` in a thread, carries progress, and
    notices a cancel or a lost claim (``check`` then raises :class:`JobStoppedError`)."""

    def __init__(self, ctx: AppContext, job_id: str, claimer: str) -> None:
        self.ctx, self.job_id, self.claimer = ctx, job_id, claimer
        self.progress_value: float | None = None
        self.stop_reason: str | None = None
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="hdmap-heartbeat")

    def __enter__(self) -> Heartbeat:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._done.set()
        self._thread.join(timeout=5)

    def _run(self) -> None:
        while not self._done.wait(self.ctx.settings.job_heartbeat_s):
            try:
                state = self.ctx.jobs.heartbeat(self.job_id, self.claimer, self.progress_value)
            except InfraError as exc:
                log.warning("heartbeat of %s failed (will try again): %s", self.job_id, exc)
                continue
            if state in ("cancelled", "lost"):
                self.stop_reason = state

    def check(self) -> None:
        if self.stop_reason:
            raise JobStoppedError(self.stop_reason)

    def progress(self, stage: str, fraction: float) -> None:
        self.progress_value = max(0.0, min(1.0, fraction))
        self.check()


def run_phase(ctx: AppContext, job_id: str, phase: Phase, claimer: str,
              timeouts: tuple[type[BaseException], ...] = ()) -> str:
    """Claim and run one phase of a job; returns what happened (for the task's log).
    ``timeouts``: the exceptions the task runner raises when the phase runs past its soft
    time limit (Celery's ``SoftTimeLimitExceeded``); the job fails with ``job.timeout``."""
    job = ctx.jobs.claim(job_id, phase, claimer)
    if job is None:
        return "skipped"
    try:
        with Heartbeat(ctx, job_id, claimer) as hb:
            if phase == "perception":
                _perception(ctx, job_id, job.session_id, claimer, hb)
            else:
                _mapping(ctx, job_id, job.session_id, claimer, hb)
    except JobStoppedError as stop:
        return f"stopped ({stop})"
    except Exception as exc:  # noqa: BLE001 -- _failed records it on the job or raises it
        # the process is being stopped: as after a kill, the claim stays, and the task
        # Celery delivers again takes it over (the same task id)
        raise_interruption(exc)
        return _failed(ctx, job_id, phase, claimer, exc, timeouts)
    if phase == "perception":
        ctx.queue.publish(job_id, "mapping")
    return "done"


def _failed(ctx: AppContext, job_id: str, phase: Phase, claimer: str, exc: Exception,
            timeouts: tuple[type[BaseException], ...]) -> str:
    """What an error does to the job: an outage of ours gives the phase back and is raised
    again (Celery retries); the user's problem, a configuration problem or a timeout fails
    the job with its code; anything else is a bug (``internal.error``, traceback logged)."""
    if isinstance(exc, InfraError):
        ctx.jobs.release(job_id, claimer)
        raise exc
    if isinstance(exc, HdmapError):
        ctx.jobs.fail(job_id, claimer, exc.code, str(exc)[:2000], exc.problems_dict())
        return f"failed ({exc.code})"
    if isinstance(exc, timeouts):
        ctx.jobs.fail(job_id, claimer, "job.timeout", f"{phase} ran past "
                      f"{ctx.settings.task_soft_time_limit_s} s and was stopped; a bundle "
                      "this long needs a larger HDMAP_TASK_SOFT_TIME_LIMIT_S, or split it")
        log.warning("job %s: %s ran past its soft time limit", job_id, phase)
        return "failed (job.timeout)"
    log.error("job %s: %s failed unexpectedly", job_id, phase, exc_info=exc)
    ctx.jobs.fail(job_id, claimer, "internal.error", f"{phase} failed unexpectedly "
                  f"({type(exc).__name__}); the operators have the details in the "
                  "worker log")
    return "failed (internal.error)"


def perceive_file(ctx: AppContext, path: Path, progress: ProgressFn | None = None,
                  validated: Callable[[], None] | None = None) -> PerceivedSession:
    """Stage 1 as every face runs it (the perception task, ``hdmap process``): read and
    validate the bundle fully (raises ``BundleError``; its warnings travel with the result),
    call ``validated``, then run the context's models (the evidence images kept when the
    settings say so). The validation's seconds are the timings' ``validate``."""
    t0 = time.perf_counter()
    session, warnings = read_session_warned(path, ctx.read_options)
    validate_s = time.perf_counter() - t0
    if validated is not None:
        validated()
    perceived = perceive_session(session, ctx.perception, ctx.pipeline_options,
                                 progress=progress, warnings=warnings)
    perceived.timings_s = {"validate": round(validate_s, 4), **perceived.timings_s}
    return perceived


def map_session(ctx: AppContext, perceived: PerceivedSession,
                dry_run: bool = False) -> SessionResult:
    """Stage 2 as every face runs it (the mapping task, ``hdmap process``): the atomic,
    idempotent apply to the context's map store, then the views of the objects the session
    missed drawn into its evidence (not on a dry run: nothing is written then)."""
    result = map_perceived(perceived, ctx.map_store, ctx.pipeline_options, dry_run=dry_run)
    if result.views is not None and not dry_run:
        opts = ctx.pipeline_options
        store_misses(ctx, result, session_region(perceived, opts.region_margin_m),
                     opts.params)
    return result


def _perception(ctx: AppContext, job_id: str, session_id: str, claimer: str,
                hb: Heartbeat) -> None:
    info = ctx.sessions.get(session_id)
    if info is None:
        raise _missing(f"no session row for {session_id}")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="hdmap-job-") as tmp:
        local = Path(tmp) / "bundle.zip"
        try:
            ctx.blobs.get_file(info.bundle_key, local)
        except KeyError:
            raise _missing(f"the stored bundle {info.bundle_key} is gone") from None
        fetch_s = time.perf_counter() - t0
        hb.check()

        def validated() -> None:
            hb.check()
            if not ctx.jobs.enter_stage(job_id, claimer, "perceiving"):
                raise JobStoppedError("lost")

        perceived = perceive_file(ctx, local, progress=hb.progress, validated=validated)
    hb.check()
    evidence_bytes = store_perceived(ctx, perceived)
    ctx.blobs.put_bytes(perceived_key(session_id), encode_perceived(perceived))
    ctx.sessions.set_track(session_id, perceived.trajectory())
    timings = {"download": round(fetch_s, 4), **perceived.timings_s}
    counts = {**perceived.counts, **({"evidence_bytes": evidence_bytes}
                                     if perceived.evidence is not None else {})}
    if not ctx.jobs.to_mapping(job_id, claimer, counts, timings):
        raise JobStoppedError("lost")


def _mapping(ctx: AppContext, job_id: str, session_id: str, claimer: str,
             hb: Heartbeat) -> None:
    try:
        data = ctx.blobs.get_bytes(perceived_key(session_id))
    except KeyError:
        raise _missing(f"the perception output of {session_id} is gone; retry the job "
                       "from perception") from None
    perceived = decode_perceived(data)
    hb.check()
    result = map_session(ctx, perceived)
    hb.check()
    ctx.jobs.succeed(job_id, claimer, result_dict(result),
                     {k: v for k, v in result.counts.items()
                      if k in ("survey_objects", "candidates")},
                     {k: v for k, v in result.timings_s.items()
                      if k in ("fetch", "align", "apply")})
    send_refit_if_due(ctx)


def result_dict(r: SessionResult) -> dict[str, Any]:
    """The job's result. ``quarantine`` (code and message) is set when the session check
    (:mod:`hdmap.mapping.session_check`) kept the session's misses and adds out of the map;
    ``session_check`` holds the figures it judged by; ``warnings`` the first
    :data:`hdmap.errors.WARNINGS_CAP` of the bundle's and the pipeline's warnings (code,
    message, file, row, hint) and ``warnings_total`` how many there were."""
    check = r.check
    return {"session_id": r.session_id, "applied": r.applied, "adds": r.adds,
            "deletes": r.deletes, "keeps": len(r.keeps), "counts": r.counts,
            "quarantine": {"code": check.code, "message": check.message}
            if check is not None and check.quarantined else None,
            "session_check": None if check is None else check.to_dict(),
            **warnings_payload(r.warnings)}


def _missing(message: str) -> HdmapError:
    from hdmap.errors import BundleError

    return BundleError(Problem("bundle.not_found", message,
                               hint="upload the bundle again"))
