"""A job that runs past the soft time limit fails with ``job.timeout`` (a real Celery
worker on the embedded default: the prefork pool raises ``SoftTimeLimitExceeded`` inside the
job; the service's catch-all for our own bugs must not take it as ``internal.error``), and
the worker goes on to the next job. The settings reach the worker: the time limits from
``HDMAP_TASK_*`` and the keyframe spacing from ``HDMAP_KEYFRAME_EVERY_S``."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import httpx
import pytest

from hdmap.lab.sim.session import SimOptions
from hdmap.lab.sim.truth import map_objects
from hdmap.lab.sim.world import WorldSpec
from hdmap.lab.sim.write import simulate
from hdmap.store.open import open_store
from tests.integration.stack import stack

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]


def test_a_job_past_the_soft_time_limit_fails_with_job_timeout(tmp_path: Path) -> None:
    res = simulate(tmp_path / "sim", SimOptions(sessions=2, seed=5, fps=5.0, duration_s=6.0,
                                                render=False, train_every=0), WorldSpec(seed=5))
    slow, quick = sorted(res.sessions, key=lambda s: s.t0_ns)
    env = {"HDMAP_PERCEPTION": "tests.reliability.plugins:faulty_oracle",
           "HDMAP_SIM_DIR": str(tmp_path / "sim"),
           "HDMAP_TEST_SLOW_SESSIONS": slow.session_id,
           "HDMAP_TEST_PERCEPTION_DELAY_S": "30",
           "HDMAP_TASK_SOFT_TIME_LIMIT_S": "3", "HDMAP_TASK_TIME_LIMIT_S": "20",
           "HDMAP_VISIBILITY_TIMEOUT_S": "40",
           # a pipeline setting reaches the worker too: a keyframe a second, not ten
           "HDMAP_KEYFRAME_EVERY_S": "1.0"}
    data = tmp_path / "data"
    with stack(data, env) as s:
        open_store(str(data / "map.sqlite")).import_objects(
            map_objects(tmp_path / "sim" / "truth" / "hdmap_before.geojson"))
        key = s.key("device", "phone-t")
        jobs = {}
        for sim in (slow, quick):
            z = Path(shutil.make_archive(str(tmp_path / sim.session_id), "zip",
                                         res.bundle(sim))).read_bytes()
            r = httpx.post(f"{s.url}/v1/bundles", content=z, timeout=60,
                           params={"session_id": sim.session_id,
                                   "sha256": hashlib.sha256(z).hexdigest()},
                           headers={"Authorization": f"Bearer {key}"})
            assert r.status_code == 201, r.text
            jobs[sim.session_id] = r.json()["job_id"]
        timed_out = s.wait_job(jobs[slow.session_id], timeout_s=120)
        assert timed_out["state"] == "failed", timed_out
        assert timed_out["error"]["code"] == "job.timeout", timed_out
        assert "3 s" in timed_out["error"]["message"]
        assert timed_out["attempts"] == 1  # the user's problem: never retried
        done = s.wait_job(jobs[quick.session_id], timeout_s=120)
        assert done["state"] == "succeeded", done
        assert 4 <= done["counts"]["keyframes"] <= 7, done["counts"]  # 6 s at 5 fps: 30 frames
        assert "internal.error" not in s.logs()
