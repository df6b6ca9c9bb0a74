"""The reaper: every ``reaper_interval_s``, re-queue jobs whose worker went silent (or stop
them past their attempts), resend jobs that never reached the broker, and abort expired
uploads. Safe to run in many processes at once (each step is one transaction)."""

from __future__ import annotations

import logging
import threading
import time

from hdmap.errors import HdmapError
from hdmap.service.context import AppContext
from hdmap.service.job import Phase

log = logging.getLogger("hdmap.reaper")


EVIDENCE_EVERY_S = 3600.0  # evidence is looked over at most this often (it lists blobs)
_evidence_reaped: dict[int, float] = {}  # id(ctx) -> monotonic time of the last look


def reap_once(ctx: AppContext, evidence_now: bool = False) -> dict[str, int]:
    """One round; the evidence older than ``HDMAP_EVIDENCE_DAYS`` is removed in the first
    round and then once every :data:`EVIDENCE_EVERY_S` (or now: ``evidence_now``)."""
    def publish(job_id: str, phase: Phase) -> None:
        ctx.queue.publish(job_id, phase)

    done = ctx.jobs.reap(publish)
    done["uploads_expired"] = ctx.uploads.expire()
    last = _evidence_reaped.get(id(ctx))
    if evidence_now or last is None or time.monotonic() - last >= EVIDENCE_EVERY_S:
        from hdmap.service.evidence import reap_evidence

        _evidence_reaped[id(ctx)] = time.monotonic()
        done["evidence_removed"] = reap_evidence(ctx)
    if any(done.values()):
        log.info("reaper: %s", done)
    return done


def start_reaper(ctx: AppContext) -> threading.Event:
    """Run the reaper in a daemon thread until the returned event is set."""
    stop = threading.Event()

    def loop() -> None:
        while not stop.wait(ctx.settings.reaper_interval_s):
            try:
                reap_once(ctx)
            except HdmapError as exc:  # the database is down: the next round tries again
                log.warning("reaper round failed: %s", exc)

    threading.Thread(target=loop, daemon=True, name="hdmap-reaper").start()
    return stop
