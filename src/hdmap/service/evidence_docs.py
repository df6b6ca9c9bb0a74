"""The evidence documents (a session's ``index.json`` and ``misses.json``) as the API reads
them: loaded from the blob store and kept a while in one cache per process
(:class:`DocCache`; ``hdmap.service.evidence`` writes them)."""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import OrderedDict
from typing import Any

from hdmap.service.context import AppContext

log = logging.getLogger("hdmap.evidence")

FORMAT = "hdmap.evidence/1"
PREFIX = "evidence/"


def index_key(session_id: str) -> str:
    return f"{PREFIX}{session_id}/index.json"


class DocCache:
    """The evidence documents the API reads, kept ``ttl_s`` (a session's index is written
    when it is perceived, its misses when it is mapped), least recently used dropped first
    beyond ``size`` documents or ``max_bytes`` (their JSON's bytes); a document not found is
    not kept (it may be written a moment later). A document kept past a re-perception or the
    reaper names images of a deleted generation: they answer 404, never other pixels. One
    per process."""

    def __init__(self, ttl_s: float = 300.0, size: int = 2048,
                 max_bytes: int = 32 * 1024 * 1024) -> None:
        self.ttl_s, self.size, self.max_bytes = ttl_s, size, max_bytes
        self._docs: OrderedDict[str, tuple[float, int, dict[str, Any]]] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()

    @property
    def bytes(self) -> int:
        return self._bytes

    def __len__(self) -> int:
        return len(self._docs)

    def get(self, ctx: AppContext, key: str) -> dict[str, Any] | None:
        now = time.monotonic()
        with self._lock:
            hit = self._docs.get(key)
            if hit is not None and now - hit[0] < self.ttl_s:
                self._docs.move_to_end(key)
                return hit[2]
        loaded = _load_json(ctx, key)
        if loaded is None:
            return None
        doc, n = loaded
        with self._lock:
            old = self._docs.pop(key, None)
            if old is not None:
                self._bytes -= old[1]
            if n <= self.max_bytes:
                self._docs[key] = (now, n, doc)
                self._bytes += n
            while len(self._docs) > self.size or self._bytes > self.max_bytes:
                self._bytes -= self._docs.popitem(last=False)[1][1]
        return doc


DOCS = DocCache()


def _load_json(ctx: AppContext, key: str) -> tuple[dict[str, Any], int] | None:
    """The evidence document at ``key`` and its size (bytes); None when there is none."""
    try:
        data = ctx.blobs.get_bytes(key)
        doc = json.loads(data)
    except KeyError:
        return None
    except ValueError:
        log.warning("evidence document %s is not JSON; ignored", key)
        return None
    ok = isinstance(doc, dict) and doc.get("format") == FORMAT
    return (doc, len(data)) if ok else None


def load_index(ctx: AppContext, session_id: str) -> dict[str, Any] | None:
    loaded = _load_json(ctx, index_key(session_id))
    return None if loaded is None else loaded[0]
