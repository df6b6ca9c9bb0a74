"""Open a map store from a URL: ``postgresql://...`` (PostGIS), ``memory`` (tests), or a
SQLite file path (``sqlite:///path`` or a plain path)."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, Protocol

from hdmap.config import Settings
from hdmap.mapping.types import MapObject
from hdmap.ports import MapStore
from hdmap.store.blobs import BlobStore, LocalBlobStore, S3BlobStore
from hdmap.store.memory import MemoryMapStore
from hdmap.store.migrate import is_postgres


class MapRepository(MapStore, Protocol):
    """A map store that can also take a surveyed map in bulk and count its objects."""

    def import_objects(self, objects: Iterable[MapObject],
                       attributes: Iterable[dict[str, Any]] | None = None) -> int: ...

    def count(self) -> int: ...


def open_blobs(settings: Settings) -> BlobStore:
    """Bundle storage from the settings: S3 when an endpoint is set (or ``blob_backend`` is
    s3), else a local directory (``blob_dir``, by default under ``data_dir``)."""
    if settings.blob_kind() == "local":
        return LocalBlobStore(settings.blob_path())
    return S3BlobStore(settings.s3_bucket, settings.s3_endpoint_url, settings.s3_region,
                       settings.s3_access_key, settings.s3_secret_key,
                       settings.s3_multipart_mb, settings.s3_timeout_s, settings.s3_retries)


def open_store(url: str) -> MapRepository:
    if url == "memory":
        return MemoryMapStore()
    if is_postgres(url):
        from hdmap.store.postgis import PostgisMapStore

        return PostgisMapStore(url)
    from hdmap.store.sqlite import SqliteMapStore

    return SqliteMapStore(url)
