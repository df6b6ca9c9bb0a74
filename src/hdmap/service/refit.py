"""The incremental apply's periodic refit (docs/persistence.md): the ``hdmap.refit`` task on
the ``mapping`` queue, sent after every ``HDMAP_REFIT_EVERY`` fast applies (by the mapping
job whose apply reached the count) or by Celery beat every ``HDMAP_REFIT_INTERVAL_S``. It
fits the detection model to every stored session and replays the map with it only when a
parameter moved by more than ``HDMAP_REFIT_TOLERANCE``; the applies meanwhile keep the
frozen model. A refit already done when a queued one runs (the count is back under N)
does nothing."""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

from kombu.exceptions import KombuError

if TYPE_CHECKING:
    from hdmap.service.context import AppContext
    from hdmap.store.incremental import RefitResult

log = logging.getLogger("hdmap.refit")
TASK = "hdmap.refit"


def refit_store(ctx: AppContext, force: bool = False) -> RefitResult | None:
    """What the task runs: the refit when the map is applied incrementally and the refit is
    due (``force``: the beat's, due or not); ``None`` when it did not run."""
    params = ctx.pipeline_options.params
    do, due = (getattr(ctx.map_store, n, None) for n in ("refit", "refit_due"))
    if params.apply_mode != "incremental" or do is None or due is None:
        return None  # the memory store keeps no incremental state
    if not force and not due(params):
        return None
    r: RefitResult = do(params, params.refit_tolerance)
    log.info("refit on %s sessions: largest change %.4g, replayed %s", r.sessions, r.change,
             r.replayed)
    return r


def send_refit_if_due(ctx: AppContext) -> bool:
    """After a mapping job: send the refit task when the applies since the last refit
    reached ``HDMAP_REFIT_EVERY`` (a broker down: the next job's apply sends it)."""
    params = ctx.pipeline_options.params
    due = getattr(ctx.map_store, "refit_due", None)
    if params.apply_mode != "incremental" or params.refit_every <= 0 or due is None or \
            not due(params):
        return False
    try:
        ctx.celery.send_task(TASK, queue="mapping", retry=False)
    except (KombuError, OSError, ConnectionError, TimeoutError) as exc:
        log.warning("could not send the refit task (the next apply will): %s", exc)
        return False
    return True
