"""Jobs and sessions as JSON: a device sees its own; analysts and admins see all; admins
retry and cancel anything (a device may cancel its own)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Request
from starlette.concurrency import run_in_threadpool

from hdmap.api.deps import Admin, AnyRole, CtxDep
from hdmap.errors import RequestError
from hdmap.service.ingest import device_of
from hdmap.service.job import STATES, Job
from hdmap.service.keys import Principal

router = APIRouter(tags=["jobs"])
OFFSET_MAX = 1_000_000_000  # beyond any table; a larger integer overflows the database's

JOB_EXAMPLE = {"job_id": "job_4f1c2a9b0d7e6c5b4a39", "session_id": "5b0c8f9e-6f0e-4a53",
               "device_id": "device-1a2b3c", "state": "perceiving", "stage": "perceiving",
               "progress": 0.42, "attempts": 1, "error": None,
               "timings": {"validating": {"started_at": "2026-12-12T20:00:01+00:00",
                                          "ended_at": "2026-12-12T20:00:02+00:00",
                                          "seconds": 1.02}},
               "counts": {}, "result": None, "created_at": "2026-12-12T20:00:00Z",
               "updated_at": "2026-12-12T20:00:05Z", "finished_at": None,
               "links": {"self": "/v1/jobs/job_4f1c2a9b0d7e6c5b4a39"}}


def _visible(job: Job | None, who: Principal, job_id: str) -> Job:
    if job is None or (who.role == "device" and job.device_id != device_of(who)):
        raise RequestError(404, "job.not_found", f"no job {job_id[:64]}")
    return job


def _out(job: Job, request: Request) -> dict[str, Any]:
    job.links = {"self": str(request.url_for("get_job", job_id=job.job_id)),
                 "session": str(request.url_for("get_session", session_id=job.session_id))}
    return job.to_dict()


NOT_FOUND: dict[int | str, dict[str, Any]] = {
    404: {"description": "No such job, or another device's (job.not_found)"}}


@router.get("/jobs/{job_id}", name="get_job", summary="One job: state, stage, progress",
            responses={200: {"content": {"application/json": {"example": JOB_EXAMPLE}}},
                       **NOT_FOUND})
async def get_job(job_id: str, request: Request, ctx: CtxDep, who: AnyRole) -> dict[str, Any]:
    """The job's state (queued, validating, perceiving, mapping, succeeded, failed,
    cancelled), stage, progress 0-1, timings per stage, attempts, and on failure its error
    code, message and problems."""
    job = await run_in_threadpool(ctx.jobs.get, job_id)
    return _out(_visible(job, who, job_id), request)


@router.get("/jobs", summary="Jobs, newest first (a device sees its own)")
async def list_jobs(request: Request, ctx: CtxDep, who: AnyRole,
                    state: Annotated[Literal[STATES] | None, Query()] = None,  # type: ignore[valid-type]
                    limit: Annotated[int, Query(ge=1, le=1000)] = 50,
                    offset: Annotated[int, Query(ge=0, le=OFFSET_MAX)] = 0) -> dict[str, Any]:
    device = device_of(who) if who.role == "device" else None
    jobs, total = await run_in_threadpool(ctx.jobs.page, device, state, limit, offset)
    return {"jobs": [_out(j, request) for j in jobs], "numberMatched": total,
            "numberReturned": len(jobs)}


@router.post("/jobs/{job_id}/cancel", summary="Cancel a queued or running job",
             responses={**NOT_FOUND, 409: {"description": "The job has finished already "
                                                          "(job.finished)"}})
async def cancel_job(job_id: str, request: Request, ctx: CtxDep,
                     who: AnyRole) -> dict[str, Any]:
    if who.role == "analyst":
        raise RequestError(403, "auth.forbidden", "an analyst key cannot cancel jobs; it "
                           "needs device (its own jobs) or admin")
    job = _visible(await run_in_threadpool(ctx.jobs.get, job_id), who, job_id)
    return _out(await run_in_threadpool(ctx.jobs.cancel, job.job_id), request)


@router.post("/jobs/{job_id}/retry", summary="Run a failed or cancelled job again (admin)",
             responses={**NOT_FOUND, 409: {"description": "Only a failed or cancelled job runs "
                                                          "again (job.not_retryable)"}})
async def retry_job(job_id: str, request: Request, ctx: CtxDep, who: Admin,
                    phase: Annotated[Literal["perception", "mapping"], Query(
                        description="mapping: reuse the stored perception output")] =
                    "perception") -> dict[str, Any]:
    job = await run_in_threadpool(ctx.jobs.retry, job_id, phase)
    await run_in_threadpool(ctx.queue.publish, job.job_id, phase)
    return _out(job, request)


@router.get("/sessions/{session_id}", name="get_session", summary="One uploaded session",
            responses={404: {"description": "No such session, or another device's "
                                            "(session.not_found)"}})
async def get_session(session_id: str, ctx: CtxDep, who: AnyRole) -> dict[str, Any]:
    s = await run_in_threadpool(ctx.sessions.get, session_id)
    if s is None or (who.role == "device" and s.device_id != device_of(who)):
        raise RequestError(404, "session.not_found", f"no session {session_id[:64]}")
    return s.to_dict()
