"""A real ``hdmap serve`` (uvicorn) process on loopback over a PostGIS map holding the
history scene (tests/integration/history_scene.py), with an analyst, an admin and a device
key; used by the API tests."""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import httpx
from sqlalchemy import insert

from hdmap.config import load_settings
from hdmap.mapping.types import MapDiff
from hdmap.service.context import AppContext
from hdmap.service.keys import create_key
from hdmap.store.open import open_store
from hdmap.store.postgis import PostgisMapStore
from hdmap.store.schema import JobRow, SessionRow
from tests.helpers import hdmap_serve
from tests.integration import history_scene, scene
from tests.integration.conftest import empty_pg


@dataclass
class Server:
    base: str
    keys: dict[str, str]
    diffs: list[MapDiff]
    store: PostgisMapStore
    t0_ns: int

    def get(self, path: str, role: str | None = "analyst", **params: Any) -> httpx.Response:
        headers = {"Authorization": f"Bearer {self.keys[role]}"} if role else {}
        return httpx.get(self.base + path, params=params, headers=headers, timeout=30)

    def json(self, path: str, **params: Any) -> Any:
        r = self.get(path, **params)
        assert r.status_code == 200, r.text
        return r.json()


def _add_sessions(ctx: AppContext) -> None:
    """Two drives in the lead's ``sessions`` table (the contract: trajectory [lon, lat, h,
    t_ns]), one with its job."""
    track = [[p[1], p[0], p[2], 10**18 + e * 10**9]
             for e in range(0, 400, 50) for p in [scene.llh(e, 0.0)]]
    far = [[10.0, 50.0, 100.0, 2 * 10**18], [10.001, 50.0, 100.0, 2 * 10**18 + 10**9]]
    now = datetime.now().astimezone()
    with ctx.engine.begin() as c:
        c.execute(insert(JobRow.__table__).values(
            job_id="job-1", session_id="drive-1", device_id="dev-a", state="succeeded",
            progress=1.0, attempts=1, timings={}, counts={}, created_at=now, updated_at=now))
        for sid, dev, tr, job in (("drive-1", "dev-a", track, "job-1"),
                                  ("drive-2", "dev-b", far, None)):
            c.execute(insert(SessionRow.__table__).values(
                session_id=sid, device_id=dev, bundle_key=f"bundles/{sid}.zip", sha256="0" * 64,
                bytes=1, job_id=job, t_start_ns=tr[0][3], t_end_ns=tr[-1][3], trajectory=tr,
                created_at=now))


@contextmanager
def serve(pg_url: str) -> Iterator[Server]:
    empty_pg(pg_url)
    tmp = Path(tempfile.mkdtemp(prefix="hdmap-api-"))
    env = {**os.environ, "HDMAP_MAP_URL": pg_url, "HDMAP_DATA_DIR": str(tmp),
           "HDMAP_RATE_LIMIT_PER_MINUTE": "1000000"}
    settings = load_settings(data_dir=tmp, map_url=pg_url, rate_limit_per_minute=1_000_000)
    ctx = AppContext(settings)
    store = open_store(pg_url)
    assert isinstance(store, PostgisMapStore)
    store.import_objects(scene.survey())
    t0 = time.time_ns()
    diffs = [store.apply(ev, scene.region(), history_scene.PARAMS)
             for ev in history_scene.sessions()]
    _add_sessions(ctx)
    keys = {role: create_key(ctx.engine, role)[1] for role in ("analyst", "admin", "device")}
    with hdmap_serve(tmp, env, wait_s=20.0) as base:
        yield Server(base, keys, diffs, store, t0)
