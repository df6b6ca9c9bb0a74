"""Publishing jobs to Celery: ids only, after the transaction that wrote the job committed.
A publish that fails (broker down) leaves the job queued and unpublished; the reaper sends
it again, so no job is lost between the database and the broker."""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

from kombu.exceptions import KombuError

from hdmap.service.jobs import JobStore, Phase

if TYPE_CHECKING:
    from celery import Celery

log = logging.getLogger("hdmap.queue")
TASKS: dict[Phase, tuple[str, str]] = {"perception": ("hdmap.perceive", "perception"),
                                       "mapping": ("hdmap.map", "mapping")}


class JobQueue:
    def __init__(self, celery: Celery, jobs: JobStore) -> None:
        self.celery, self.jobs = celery, jobs

    def publish(self, job_id: str, phase: Phase) -> bool:
        name, queue = TASKS[phase]
        try:
            self.celery.send_task(name, args=[job_id], queue=queue, retry=True,
                                  retry_policy={"max_retries": 3, "interval_start": 0.2,
                                                "interval_step": 0.5, "interval_max": 2})
        except (KombuError, OSError, ConnectionError, TimeoutError) as exc:  # broker down
            log.warning("could not publish %s for %s (the reaper will resend it): %s",
                        phase, job_id, exc)
            return False
        self.jobs.mark_published(job_id)
        return True
