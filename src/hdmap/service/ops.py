"""What operators watch: queue depth per queue, live workers, jobs by state, throughput over
the last hour, stage latencies (p50, p95), recent failures with their codes."""

from __future__ import annotations

import logging
import threading
from datetime import datetime, timedelta
from typing import Any

import numpy as np
from sqlalchemy import inspect, select, text

from hdmap.service.celery import QUEUES
from hdmap.service.context import AppContext
from hdmap.service.db import as_utc, now, transaction
from hdmap.service.job import quarantine_of
from hdmap.store.schema import metadata

log = logging.getLogger("hdmap.ops")
_J = metadata.tables["jobs"]
STAGES = ("validating", "perceiving", "mapping")
QUARANTINE_LIST = 50  # quarantined sessions /v1/ops lists ...
QUARANTINE_SCAN = 2000  # ... among this many of the latest succeeded jobs


class UploadCounter:
    """Bytes received by this API process (a Prometheus counter)."""

    def __init__(self) -> None:
        self.bytes = 0
        self.uploads_completed = 0
        self._lock = threading.Lock()

    def add(self, n: int) -> None:
        with self._lock:
            self.bytes += n


def queue_depths(ctx: AppContext) -> dict[str, int | None]:
    """Messages waiting in each queue (None when the broker cannot be asked)."""
    url = ctx.settings.broker_url()
    out: dict[str, int | None] = {}
    try:
        if url.startswith("redis"):
            import redis

            r = redis.Redis.from_url(url, socket_timeout=2)
            for q in QUEUES:  # kombu keeps one list per priority step: q, q\x06\x163, ...
                keys = [q, *[k.decode() for k in r.scan_iter(match=f"{q}\x06\x16*")]]
                out[q] = int(sum(int(r.llen(k)) for k in keys))
        else:
            from sqlalchemy import create_engine

            eng = create_engine(url.removeprefix("sqla+"))
            with eng.connect() as c:
                if not inspect(c).has_table("kombu_message"):  # no message sent yet
                    eng.dispose()
                    return {q: 0 for q in QUEUES}
                for q in QUEUES:
                    row = c.execute(text(
                        "SELECT count(*) FROM kombu_message m JOIN kombu_queue q ON "
                        "m.queue_id = q.id WHERE q.name = :q AND m.visible"), {"q": q}).first()
                    out[q] = int(row[0]) if row else 0
            eng.dispose()
    except Exception as exc:  # a broker that cannot answer is shown as unknown, not an error
        log.warning("queue depth unavailable: %s", exc, exc_info=True)
        return {q: None for q in QUEUES}
    return out


def live_workers(ctx: AppContext, timeout_s: float = 1.0) -> list[dict[str, Any]]:
    try:
        replies = ctx.celery.control.inspect(timeout=timeout_s).active_queues() or {}
    except Exception as exc:  # no broker, no answer: nobody is known to be alive
        log.warning("worker inspection failed: %s", exc, exc_info=True)
        return []
    return [{"name": name, "queues": sorted(q["name"] for q in queues)}
            for name, queues in sorted(replies.items())]


def job_stats(ctx: AppContext, hours: float = 1.0) -> dict[str, Any]:
    since = now() - timedelta(hours=hours)
    rows = transaction(ctx.engine, lambda c: c.execute(select(
        _J.c.job_id, _J.c.state, _J.c.error_code, _J.c.error_message, _J.c.timings,
        _J.c.created_at, _J.c.finished_at, _J.c.session_id).where(
            _J.c.finished_at >= since).order_by(_J.c.finished_at.desc())).all())
    durations: dict[str, list[float]] = {s: [] for s in STAGES}
    total: list[float] = []
    failures: list[dict[str, Any]] = []
    succeeded = 0
    for r in rows:
        timings = r.timings or {}
        for s in STAGES:
            sec = (timings.get(s) or {}).get("seconds")
            if isinstance(sec, int | float):
                durations[s].append(float(sec))
        if r.state == "succeeded":
            succeeded += 1
            fin, created = as_utc(r.finished_at), as_utc(r.created_at)
            if fin and created:
                total.append((fin - created).total_seconds())
        elif r.state == "failed" and len(failures) < 20:
            failures.append({"job_id": r.job_id, "session_id": r.session_id,
                             "code": r.error_code, "message": (r.error_message or "")[:300],
                             "finished_at": _iso(as_utc(r.finished_at))})
    def pct(v: list[float]) -> dict[str, Any]:
        if not v:
            return {"p50_s": None, "p95_s": None, "n": 0}
        a = np.asarray(v)
        return {"p50_s": round(float(np.percentile(a, 50)), 3),
                "p95_s": round(float(np.percentile(a, 95)), 3), "n": len(v)}

    return {"window_hours": hours, "succeeded": succeeded,
            "failed": sum(1 for r in rows if r.state == "failed"),
            "throughput_per_hour": round(succeeded / hours, 2),
            "stage_latency": {s: pct(v) for s, v in durations.items()},
            "job_latency": pct(total), "recent_failures": failures}


def overview(ctx: AppContext) -> dict[str, Any]:
    return {"time": _iso(now()), "queues": queue_depths(ctx), "workers": live_workers(ctx),
            "jobs_by_state": ctx.jobs.counts_by_state(), "last_hour": job_stats(ctx, 1.0),
            "quarantined_sessions": quarantined_sessions(ctx)}


def quarantined_sessions(ctx: AppContext, limit: int = QUARANTINE_LIST,
                         scan: int = QUARANTINE_SCAN) -> dict[str, Any]:
    """The sessions the session check quarantined (newest first, at most ``limit``), among
    the last ``scan`` jobs that succeeded: session, job, device, code and why."""
    rows = transaction(ctx.engine, lambda c: c.execute(select(
        _J.c.job_id, _J.c.session_id, _J.c.device_id, _J.c.result, _J.c.finished_at).where(
            _J.c.state == "succeeded").order_by(_J.c.finished_at.desc()).limit(scan)).all())
    found = []
    for r in rows:
        q = quarantine_of(r.result)
        if q is not None:
            found.append({"session_id": r.session_id, "job_id": r.job_id,
                          "device_id": r.device_id, "code": q.get("code"),
                          "message": q.get("message"),
                          "finished_at": _iso(as_utc(r.finished_at))})
    by_code: dict[str, int] = {}
    for f in found:
        by_code[str(f["code"])] = by_code.get(str(f["code"]), 0) + 1
    return {"count": len(found), "by_code": by_code, "sessions": found[:limit],
            "scanned_jobs": len(rows)}


def _iso(t: datetime | None) -> str | None:
    return None if t is None else t.isoformat().replace("+00:00", "Z")
