"""A real Celery worker process runs the whole pipeline: bundle from the blob store, the
reference ONNX models, the map in a SQLite store; a retried job changes nothing."""

from __future__ import annotations

import os
import shutil
import sqlite3
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from hdmap.sim.session import SimOptions
from hdmap.sim.truth import map_objects
from hdmap.sim.world import WorldSpec
from hdmap.sim.write import simulate
from hdmap.store.blobs import LocalBlobStore
from hdmap.store.sqlite import SqliteMapStore
from tests.integration.celery_worker import REPO, celery_worker

REDIS_URL = "redis://127.0.0.1:6379/13"


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    root = tmp_path_factory.mktemp("job")
    res = simulate(root / "sim", SimOptions(sessions=1, seed=4, fps=10.0, duration_s=12.0,
                                            train_every=0), WorldSpec(seed=4))
    sid = res.sessions[0].session_id
    archive = shutil.make_archive(str(root / sid), "zip", res.bundle(res.sessions[0]))
    LocalBlobStore(root / "blobs").put_file(f"sessions/{sid}.zip", Path(archive))
    store = SqliteMapStore(root / "map.sqlite")
    store.import_objects(map_objects(root / "sim" / "truth" / "hdmap_before.geojson"))
    env = {"HDMAP_REDIS_URL": REDIS_URL, "HDMAP_BLOB_DIR": str(root / "blobs"),
           "HDMAP_MAP_URL": str(root / "map.sqlite"), "HDMAP_MODELS_DIR": str(REPO / "models")}
    with celery_worker(env):
        yield {"key": f"sessions/{sid}.zip", "sid": sid, "db": root / "map.sqlite"}


def _run(task: str, *args: str) -> dict[str, Any]:
    os.environ["HDMAP_REDIS_URL"] = REDIS_URL
    from workers.app import make_app

    r = make_app().send_task(task, args=list(args), queue="bundles")
    deadline = time.monotonic() + 240
    while not r.ready() and time.monotonic() < deadline:
        time.sleep(0.5)
    out: dict[str, Any] = r.get(timeout=1)
    return out


@pytest.mark.integration
def test_worker_processes_a_stored_bundle(setup: dict[str, Any]) -> None:
    first = _run("hdmap.process_bundle", setup["key"])
    assert first["ok"] and first["applied"] and first["session_id"] == setup["sid"]
    assert first["counts"]["keyframes"] > 50 and first["counts"]["detections"] > 0
    again = _run("hdmap.process_bundle", setup["key"])  # a retried job
    assert again["ok"] and not again["applied"]
    with sqlite3.connect(setup["db"]) as c:
        assert c.execute("SELECT count(*) FROM map_revisions").fetchone()[0] == 1
    missing = _run("hdmap.process_bundle", "sessions/none.zip")
    assert not missing["ok"] and missing["problems"][0]["code"] == "bundle.not_found"
