"""A real Celery worker process, over the real Redis, runs the validate task."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.integration.celery_worker import celery_worker

REDIS_URL = "redis://127.0.0.1:6379/14"
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def worker() -> Iterator[None]:
    with celery_worker({"HDMAP_REDIS_URL": REDIS_URL}):
        yield


@pytest.mark.integration
def test_worker_validates_bundles(worker: None, bundle: Path, monkeypatch: pytest.MonkeyPatch,
                                  tmp_path: Path) -> None:
    monkeypatch.setenv("HDMAP_REDIS_URL", REDIS_URL)
    from workers.app import make_app

    app = make_app()
    good = app.send_task("hdmap.validate_bundle", args=[str(bundle)], queue="bundles")
    bad = app.send_task("hdmap.validate_bundle", args=[str(tmp_path / "missing")],
                        queue="bundles")
    deadline = time.monotonic() + 60
    while not (good.ready() and bad.ready()) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert good.get(timeout=1)["ok"] is True
    result = bad.get(timeout=1)
    assert result["ok"] is False and result["problems"][0]["code"] == "bundle.not_found"
