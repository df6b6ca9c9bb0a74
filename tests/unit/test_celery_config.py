"""The Celery settings that keep long jobs safe, as the worker gets them from
:func:`workers.app.make_app` (../shared/design/service.md): late acks, requeue when a worker
dies, prefetch 1, soft < hard time limit < Redis visibility timeout (broker and result
transport), memory and task recycling; the settings refuse limits out of order."""

from __future__ import annotations

import pytest
from pydantic import ValidationError
from workers.app import QUEUES, make_app

from hdmap.config import Settings


def test_redis_app_has_the_long_job_settings(tmp_path) -> None:  # type: ignore[no-untyped-def]
    s = Settings(data_dir=tmp_path, redis_url="redis://127.0.0.1:6379/5",
                 task_soft_time_limit_s=100, task_time_limit_s=120, visibility_timeout_s=150,
                 worker_max_memory_per_child_kb=123_456, worker_max_tasks_per_child=7)
    c = make_app(s).conf
    assert c.task_acks_late is True and c.task_reject_on_worker_lost is True
    assert c.worker_prefetch_multiplier == 1
    assert (c.task_soft_time_limit, c.task_time_limit) == (100, 120)
    assert c.broker_transport_options == {"visibility_timeout": 150}
    assert c.result_backend_transport_options == {"visibility_timeout": 150}
    assert c.worker_max_memory_per_child == 123_456 and c.worker_max_tasks_per_child == 7
    assert c.worker_cancel_long_running_tasks_on_connection_loss is True
    assert sorted(q.name for q in c.task_queues) == sorted(QUEUES)
    assert c.task_routes["hdmap.perceive"]["queue"] == "perception"
    assert c.task_routes["hdmap.map"]["queue"] == "mapping"
    assert c.broker_url == "redis://127.0.0.1:6379/5"


def test_embedded_broker_gets_no_redis_options(tmp_path) -> None:  # type: ignore[no-untyped-def]
    c = make_app(Settings(data_dir=tmp_path)).conf
    assert c.broker_url.startswith("sqla+sqlite")
    assert c.broker_transport_options == {}  # kombu's SQLAlchemy transport: create_engine's


@pytest.mark.parametrize(("soft", "hard", "vis"), [(120, 120, 150), (100, 160, 150),
                                                    (200, 120, 150)])
def test_limits_out_of_order_are_refused(tmp_path, soft: int, hard: int,  # type: ignore[no-untyped-def]
                                         vis: int) -> None:
    with pytest.raises(ValidationError, match="task_soft_time_limit_s < task_time_limit_s"):
        Settings(data_dir=tmp_path, task_soft_time_limit_s=soft, task_time_limit_s=hard,
                 visibility_timeout_s=vis)


def test_the_refit_runs_on_the_mapping_queue_and_on_a_beat_schedule_when_asked() -> None:
    from hdmap.config import Settings
    from hdmap.service.celery import make_app

    app = make_app(Settings(refit_interval_s=600.0))
    assert app.conf.task_routes["hdmap.refit"] == {"queue": "mapping"}
    entry = app.conf.beat_schedule["hdmap-refit"]
    assert (entry["task"], entry["schedule"], entry["kwargs"], entry["options"]["queue"]) == (
        "hdmap.refit", 600.0, {"force": True}, "mapping")
    assert not make_app(Settings()).conf.beat_schedule  # 0: no schedule
