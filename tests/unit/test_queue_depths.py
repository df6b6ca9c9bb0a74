"""Queue depths on the embedded broker (kombu's SQLAlchemy transport on SQLite): 0 before any
message was sent (its tables do not exist yet; this logged a traceback on every /v1/ops),
then the messages waiting, counted per queue."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from hdmap.config import load_settings
from hdmap.service.context import AppContext
from hdmap.service.ops import queue_depths


def test_embedded_broker_before_and_after_a_message(tmp_path: Path,
                                                    caplog: pytest.LogCaptureFixture) -> None:
    ctx = AppContext(load_settings(data_dir=tmp_path))
    with caplog.at_level(logging.WARNING):
        assert queue_depths(ctx) == {"perception": 0, "mapping": 0}
    assert not [r for r in caplog.records if r.exc_info], "no traceback for a fresh broker"
    ctx.celery.send_task("hdmap.perceive", args=["job_x"], queue="perception")
    ctx.celery.send_task("hdmap.perceive", args=["job_y"], queue="perception")
    assert queue_depths(ctx) == {"perception": 2, "mapping": 0}
