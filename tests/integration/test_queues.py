"""Queues by workload: a worker on ``perception`` alone takes a job as far as ``mapping`` and
no further; a worker on ``mapping`` alone finishes it. So each kind of worker can run where
it belongs (GPU machines, next to the database), on Redis and on the embedded broker."""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import httpx
import pytest

from tests.conftest import EXAMPLE
from tests.integration.stack import stack

pytestmark = pytest.mark.integration


@pytest.mark.parametrize("broker", ["embedded", "redis"])
def test_each_queue_has_its_own_workers(tmp_path: Path, broker: str) -> None:
    env = {"HDMAP_PERCEPTION": "tests.reliability.plugins:no_perception"}
    if broker == "redis":
        env["HDMAP_REDIS_URL"] = "redis://127.0.0.1:6379/10"
        import subprocess

        subprocess.run(["redis-cli", "-n", "10", "flushdb"], capture_output=True, check=False)
    d = tmp_path / "b"
    shutil.copytree(EXAMPLE, d)
    z = Path(shutil.make_archive(str(tmp_path / "b"), "zip", d))
    sid = json.loads((d / "manifest.json").read_text())["session_id"]
    with stack(tmp_path / "data", env, workers=0) as s:
        s.start_worker(queues="perception")
        r = httpx.post(f"{s.url}/v1/bundles", params={"session_id": sid},
                       content=z.read_bytes(), timeout=60,
                       headers={"Authorization": f"Bearer {s.key('device', 'q')}"})
        assert r.status_code == 201, r.text
        job_id = r.json()["job_id"]
        job = s.wait_job(job_id, 180, states=("mapping", "succeeded", "failed"))
        assert job["state"] == "mapping", job
        time.sleep(4)  # nobody consumes the mapping queue: the job waits there
        with s.client() as c:
            assert c.get(f"/jobs/{job_id}").json()["state"] == "mapping"
        s.start_worker(queues="mapping")
        job = s.wait_job(job_id, 180)
        assert job["state"] == "succeeded", (job, s.logs())
        assert job["timings"]["attempts"] == {"perception": 1, "mapping": 1}
