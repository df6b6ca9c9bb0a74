"""A prefork worker recycles its pool children (``worker_max_tasks_per_child``) from a parent
that already talks to PostgreSQL (its reaper): the new children must not share the parent's
connections. Before the fix, 32 of 1,000 jobs failed with "prepared statement already
exists" once children were recycled."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import httpx
import pytest

from tests.conftest import EXAMPLE
from tests.integration.conftest import ADMIN_URL
from tests.integration.stack import fresh_pg, stack

pytestmark = pytest.mark.integration


def test_recycled_children_share_no_connection(tmp_path: Path) -> None:
    zips = []
    for i in range(30):
        d = tmp_path / f"b{i}"
        shutil.copytree(EXAMPLE, d)
        m = json.loads((d / "manifest.json").read_text())
        m["session_id"] = f"0e000000-0000-4000-8000-{i:012d}"
        (d / "manifest.json").write_text(json.dumps(m))
        zips.append((m["session_id"], Path(shutil.make_archive(str(d), "zip", d))))
    with fresh_pg(ADMIN_URL) as pg:
        env = {"HDMAP_MAP_URL": pg, "HDMAP_REDIS_URL": "redis://127.0.0.1:6379/9",
               "HDMAP_PERCEPTION": "tests.reliability.plugins:no_perception",
               "HDMAP_WORKER_MAX_TASKS_PER_CHILD": "1", "HDMAP_REAPER_INTERVAL_S": "0.2"}
        import subprocess

        subprocess.run(["redis-cli", "-n", "9", "flushdb"], capture_output=True, check=False)
        with stack(tmp_path / "data", env, workers=1) as s:
            key = s.key("device", "recycle")
            ids = []
            for sid, z in zips:
                r = httpx.post(f"{s.url}/v1/bundles", params={"session_id": sid},
                               content=z.read_bytes(), timeout=60,
                               headers={"Authorization": f"Bearer {key}"})
                assert r.status_code == 201, r.text
                ids.append(r.json()["job_id"])
            jobs = [s.wait_job(j, 240) for j in ids]
            assert [j["state"] for j in jobs] == ["succeeded"] * len(jobs), (
                [j.get("error") for j in jobs], s.logs())
            assert "already exists" not in s.logs()
