"""What a process builds once -- the service database, the map store, the blob store, the
models, the Celery app and queue -- from one :class:`hdmap.config.Settings`. The CLI, each
worker process and the API each hold one :class:`AppContext`; nothing is built at import."""

from __future__ import annotations

import importlib
import threading
from functools import cached_property
from typing import TYPE_CHECKING, Any

from hdmap.bundle.open import ReadOptions
from hdmap.config import Settings
from hdmap.errors import ConfigError, raise_interruption
from hdmap.pipeline.run import PipelineOptions
from hdmap.ports import Perception
from hdmap.service import options

if TYPE_CHECKING:
    from celery import Celery
    from sqlalchemy import Engine

    from hdmap.service.jobs import JobStore
    from hdmap.service.queue import JobQueue
    from hdmap.service.sessions import SessionStore
    from hdmap.service.uploads import UploadService
    from hdmap.store.blobs import BlobStore
    from hdmap.store.open import MapRepository


class AppContext:
    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self._lock = threading.Lock()
        settings.data_dir.mkdir(parents=True, exist_ok=True)

    @cached_property
    def read_options(self) -> ReadOptions:
        return options.read_options(self.settings)

    @cached_property
    def pipeline_options(self) -> PipelineOptions:
        return options.pipeline_options(self.settings)

    @cached_property
    def engine(self) -> Engine:
        from hdmap.service.db import open_engine

        return open_engine(self.settings.service_db_url())

    @cached_property
    def jobs(self) -> JobStore:
        from hdmap.service.jobs import JobStore

        return JobStore(self.engine, self.settings)

    @cached_property
    def sessions(self) -> SessionStore:
        from hdmap.service.sessions import SessionStore

        return SessionStore(self.engine)

    @cached_property
    def map_store(self) -> MapRepository:
        from hdmap.store.open import open_store

        return open_store(self.settings.map_store_url())

    @cached_property
    def blobs(self) -> BlobStore:
        from hdmap.store.open import open_blobs

        blobs = open_blobs(self.settings)
        ensure = getattr(blobs, "ensure_bucket", None)
        if ensure is not None:
            ensure()
        return blobs

    @cached_property
    def celery(self) -> Celery:
        from hdmap.service.celery import make_app

        return make_app(self.settings)

    @cached_property
    def queue(self) -> JobQueue:
        from hdmap.service.queue import JobQueue

        return JobQueue(self.celery, self.jobs)

    @cached_property
    def uploads(self) -> UploadService:
        from hdmap.service.uploads import UploadService

        return UploadService(self)

    @cached_property
    def perception(self) -> Perception:
        """The models, loaded once per process: ``HDMAP_PERCEPTION`` is ``onnx`` (the
        reference models, or ``HDMAP_MODELS_DIR``) or ``module:factory`` for a plug-in."""
        return load_perception(self.settings)


def load_perception(s: Settings) -> Perception:
    spec = s.perception
    if spec == "onnx":
        from pathlib import Path

        from hdmap.perception.onnx import load_models

        return load_models(Path(s.models_dir) if s.models_dir else None,
                           threads=s.perception_threads, providers=s.onnx_providers,
                           real_every=s.real_detector_every)
    module, _, name = spec.partition(":")
    try:
        factory: Any = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError, ValueError) as exc:
        raise_interruption(exc)  # not the plug-in's fault: the process is being stopped
        raise ConfigError("config.bad_perception", f"HDMAP_PERCEPTION={spec!r}: cannot load "
                          f"it ({exc}); use 'onnx' or 'module:factory'") from exc
    got: Perception = factory(s)
    return got
