"""The application layer: what the CLI, the Celery workers and the HTTP API all call.

``options`` turns :class:`hdmap.config.Settings` into reader / pipeline options (the one place
for defaults); ``context`` is what a process builds once (stores, blobs, models, queue);
``jobs``, ``keys``, ``uploads``, ``ingest`` and ``process`` are the use cases.
"""
