"""The Celery application's configuration, built by :func:`make_app` from the settings (the
service layer builds its task queue with it; ``workers.app`` builds the workers' app with it).

Settings that keep long jobs safe (../shared/design/service.md): late acks and requeue when a
worker dies (the job's attempt limit stops a poison bundle), prefetch 1, soft and hard time
limits, a visibility timeout above the hard limit (broker and result transport options),
memory recycling, and long tasks cancelled when the broker connection is lost (they are
redelivered). Queues by workload: ``perception`` (GPU-capable) and ``mapping`` (database,
and the incremental apply's refit, ``hdmap.refit``: on a beat schedule with
``HDMAP_REFIT_INTERVAL_S``, one ``celery beat`` or ``hdmap worker --beat`` per deployment).
"""

from __future__ import annotations

from celery import Celery
from kombu import Exchange, Queue

from hdmap.config import Settings, load_settings

QUEUES = ("perception", "mapping")


def make_app(settings: Settings | None = None) -> Celery:
    s = settings or load_settings()
    broker = s.broker_url()
    # Redis redelivers an unacked task after visibility_timeout: keep it above the hard time
    # limit. (kombu's SQLAlchemy transport, the embedded broker, has no such timer; it hands
    # its options to create_engine, so it gets none.)
    transport = {"visibility_timeout": s.visibility_timeout_s} if broker.startswith(
        ("redis", "rediss")) else {}
    app = Celery("hdmap", broker=broker, include=["workers.tasks"])
    app.conf.update(
        task_acks_late=True, task_reject_on_worker_lost=True, worker_prefetch_multiplier=1,
        task_default_queue="perception", task_default_exchange="perception",
        task_default_routing_key="perception",
        task_queues=[Queue(q, Exchange(q, type="direct"), routing_key=q) for q in QUEUES],
        task_routes={"hdmap.perceive": {"queue": "perception"},
                     "hdmap.map": {"queue": "mapping"},
                     "hdmap.refit": {"queue": "mapping"}},
        task_ignore_result=True, result_backend=None,
        task_soft_time_limit=s.task_soft_time_limit_s, task_time_limit=s.task_time_limit_s,
        broker_transport_options=transport, result_backend_transport_options=transport,
        worker_max_memory_per_child=s.worker_max_memory_per_child_kb,
        worker_max_tasks_per_child=s.worker_max_tasks_per_child,
        worker_cancel_long_running_tasks_on_connection_loss=True,
        broker_connection_retry_on_startup=True,
        task_serializer="json", accept_content=["json"], worker_send_task_events=True,
        task_send_sent_event=True, worker_hijack_root_logger=False)
    if s.refit_interval_s > 0:  # the periodic refit of the incremental apply (celery beat)
        app.conf.beat_schedule = {"hdmap-refit": {
            "task": "hdmap.refit", "schedule": s.refit_interval_s, "kwargs": {"force": True},
            "options": {"queue": "mapping", "expires": s.refit_interval_s}}}
    return app

