"""The workers' Celery application: :func:`hdmap.service.celery.make_app` from the settings.
``workers.app.app`` (for ``celery -A workers.app`` and Flower) is built on first access, not
at import; the tasks are in :mod:`workers.tasks`."""

from __future__ import annotations

from typing import Any

from hdmap.service.celery import QUEUES, make_app

__all__ = ["QUEUES", "make_app"]


def __getattr__(name: str) -> Any:
    if name == "app":
        built = make_app()
        globals()["app"] = built
        return built
    raise AttributeError(name)
