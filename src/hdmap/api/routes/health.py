"""``/healthz`` (the process answers) and ``/readyz`` (database, broker and blob store
answer); neither needs a key."""

from __future__ import annotations

import logging
import time
from typing import Any

from fastapi import APIRouter
from sqlalchemy import text
from starlette.concurrency import run_in_threadpool

from hdmap.api.deps import CtxDep
from hdmap.api.problems import problem
from hdmap.service.context import AppContext

router = APIRouter(tags=["health"])
log = logging.getLogger("hdmap.api")


@router.get("/healthz", summary="Alive")
async def healthz() -> dict[str, str]:
    return {"status": "ok"}


def _checks(ctx: AppContext) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, fn in (("database", lambda: _db(ctx)), ("broker", lambda: _broker(ctx)),
                     ("blobs", lambda: ctx.blobs.exists("readyz-probe"))):
        t0 = time.perf_counter()
        try:
            fn()
            out[name] = {"ok": True, "ms": round((time.perf_counter() - t0) * 1000, 1)}
        except Exception as exc:  # any client library's failure means "not ready"
            log.exception("readiness check %s failed", name)
            out[name] = {"ok": False, "error": f"{type(exc).__name__}: {str(exc)[:200]}"}
    return out


def _db(ctx: AppContext) -> None:
    with ctx.engine.connect() as c:
        c.execute(text("SELECT 1"))


def _broker(ctx: AppContext) -> None:
    with ctx.celery.connection_for_write() as conn:
        conn.ensure_connection(max_retries=1, timeout=2)


@router.get("/readyz", summary="Ready: database, broker and blob store answer")
async def readyz(ctx: CtxDep) -> Any:
    checks = await run_in_threadpool(_checks, ctx)
    if all(c["ok"] for c in checks.values()):
        return {"status": "ready", "checks": checks}
    return problem(503, "service.not_ready", "a dependency is down: "
                   + ", ".join(k for k, v in checks.items() if not v["ok"]), checks=checks)
