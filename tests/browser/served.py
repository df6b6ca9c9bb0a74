"""A real ``hdmap serve`` (uvicorn) process on the embedded default (SQLite map and service
tables) for the viewer's browser tests, with a map put in place before it starts; and the
page steps the tests share (typing the key, reading what is drawn)."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx

from hdmap.config import load_settings
from hdmap.service.context import AppContext
from hdmap.service.keys import create_key
from tests.helpers import hdmap_serve


@dataclass
class Served:
    base: str
    keys: dict[str, str]

    def get(self, path: str, role: str = "analyst") -> httpx.Response:
        return httpx.get(self.base + path, timeout=30,
                         headers={"Authorization": f"Bearer {self.keys[role]}"})

    def features(self, collection: str) -> list[dict[str, Any]]:
        """Every feature of a collection, straight from the API (httpx, following next)."""
        url: str | None = f"{self.base}/v1/collections/{collection}/items?limit=10000"
        out: list[dict[str, Any]] = []
        while url:
            r = httpx.get(url, headers={"Authorization": f"Bearer {self.keys['analyst']}"},
                          timeout=30)
            assert r.status_code == 200, r.text
            doc = r.json()
            out += doc["features"]
            url = next((link["href"] for link in doc.get("links", [])
                        if link["rel"] == "next"), None)
        return out


@contextmanager
def serve(setup: Callable[[AppContext], None]) -> Iterator[Served]:
    """``setup(ctx)`` fills a fresh data directory's store; then ``hdmap serve`` runs on it
    (until the block ends) with an analyst, an admin and a device key."""
    tmp = Path(tempfile.mkdtemp(prefix="hdmap-viewer-"))
    env = {**os.environ, "HDMAP_DATA_DIR": str(tmp), "HDMAP_RATE_LIMIT_PER_MINUTE": "1000000",
           "HDMAP_LOG_LEVEL": "warning"}
    env.pop("HDMAP_MAP_URL", None)
    env.pop("HDMAP_DATABASE_URL", None)
    ctx = AppContext(load_settings(data_dir=tmp, rate_limit_per_minute=1_000_000))
    setup(ctx)
    keys = {role: create_key(ctx.engine, role)[1] for role in ("analyst", "admin", "device")}
    with hdmap_serve(tmp, env) as base:
        yield Served(base, keys)


def dom_ids(page: Any, layer: str) -> set[str]:
    ids: list[str] = page.eval_on_selector_all(
        f'[data-layer="{layer}"]', "els => els.map(e => e.getAttribute('data-id'))")
    return set(ids)


def drawable(features: list[dict[str, Any]]) -> set[str]:
    return {str(f["id"]) for f in features if f.get("geometry")}


def enter_key(page: Any, key: str) -> None:
    page.fill("#api-key", key)
    page.click("#api-key-save")
    # a function, not a string: the page's CSP forbids eval, which a string predicate needs
    page.wait_for_function("() => { const s = document.getElementById('status'); "
                           "return s.textContent.includes('objects') || s.className === 'error'; }")
