"""The Celery application, built by a function from the settings (nothing at import time
except the module-level ``app`` that the ``celery -A workers.app`` command line needs)."""

from __future__ import annotations

from celery import Celery

from hdmap.config import Settings, load_settings


def make_app(settings: Settings | None = None) -> Celery:
    s = settings or load_settings()
    celery = Celery("hdmap", broker=s.redis_url, backend=s.redis_url, include=["workers.tasks"])
    celery.conf.update(task_acks_late=True, task_reject_on_worker_lost=True,
                       worker_prefetch_multiplier=1, task_default_queue="bundles",
                       task_serializer="json", result_serializer="json", accept_content=["json"])
    return celery


app = make_app()
