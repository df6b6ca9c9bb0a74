"""The reaper: every ``reaper_interval_s``, re-queue jobs whose worker went silent (or stop
them past their attempts), resend jobs that never reached the broker, and abort expired
uploads. Safe to run in many processes at once (each step is one transaction)."""

from __future__ import annotations

import logging
import threading

from hdmap.errors import HdmapError
from hdmap.service.context import AppContext
from hdmap.service.jobs import Phase

log = logging.getLogger("hdmap.reaper")


def reap_once(ctx: AppContext) -> dict[str, int]:
    def publish(job_id: str, phase: Phase) -> None:
        ctx.queue.publish(job_id, phase)

    done = ctx.jobs.reap(publish)
    done["uploads_expired"] = ctx.uploads.expire()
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
