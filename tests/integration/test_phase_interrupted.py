"""``run_phase`` when the process is being stopped during a phase (the race that
``tests/reliability/test_faults.py``'s Redis restart hit): the stop is passed on and the job
is left as a killed process leaves it, claimed and not failed, so the task Celery delivers
again (the same task id) takes it over. The same
plug-in failing to import for a real reason fails the job with ``config.bad_perception``.
A real job on the embedded service database (SQLite) and local blob storage, a simulated
bundle; only the perception plug-in is the test's."""

from __future__ import annotations

import hashlib
import shutil
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from hdmap.config import load_settings
from hdmap.lab.sim.session import SimOptions
from hdmap.lab.sim.world import WorldSpec
from hdmap.lab.sim.write import simulate
from hdmap.service.context import AppContext
from hdmap.service.db import transaction
from hdmap.service.jobs import JobStore
from hdmap.service.process import run_phase
from hdmap.service.sessions import SessionStore

STOPPED = '''
try:
    raise SystemExit(-241)  # billiard's SIGTERM handler, inside a pybind11 module's import
except SystemExit as stop:
    raise ImportError("initialization failed") from stop
'''
BROKEN = 'raise ImportError("No module named \'onnxruntime_pybind11_state\'")\n'


@pytest.fixture(scope="module")
def bundle_zip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("interrupted")
    res = simulate(root / "sim", SimOptions(sessions=1, seed=5, fps=2.0, duration_s=4.0,
                                            render=False, train_every=0), WorldSpec(seed=5))
    s = res.sessions[0]
    return Path(shutil.make_archive(str(root / s.session_id), "zip", res.bundle(s)))


@pytest.fixture
def plugins(tmp_path: Path) -> Iterator[None]:
    (tmp_path / "pl_stopped_import.py").write_text(STOPPED)
    (tmp_path / "pl_broken_import.py").write_text(BROKEN)
    sys.path.insert(0, str(tmp_path))
    yield
    sys.path.remove(str(tmp_path))
    for name in ("pl_stopped_import", "pl_broken_import"):
        sys.modules.pop(name, None)


def _job(tmp_path: Path, bundle: Path, perception: str) -> tuple[AppContext, str]:
    ctx = AppContext(load_settings(data_dir=tmp_path / "data", perception=perception))
    sid = bundle.stem
    key = f"bundles/{sid}.zip"
    ctx.blobs.put_file(key, bundle)

    def run(c: object) -> str:
        from sqlalchemy import Connection

        assert isinstance(c, Connection)
        job_id = JobStore.insert(c, sid, "phone-t")
        SessionStore.insert(c, sid, "phone-t", None, key,
                            hashlib.sha256(bundle.read_bytes()).hexdigest(),
                            bundle.stat().st_size, job_id)
        return job_id

    return ctx, transaction(ctx.engine, run)


def test_a_stop_during_the_phase_is_passed_on_and_the_job_is_not_failed(
        tmp_path: Path, bundle_zip: Path, plugins: None) -> None:
    ctx, job_id = _job(tmp_path, bundle_zip, "pl_stopped_import:factory")
    with pytest.raises(SystemExit):
        run_phase(ctx, job_id, "perception", "task-1")
    job = ctx.jobs.get(job_id)
    assert job is not None
    assert (job.state, job.claimed_by, job.error_code) == ("perceiving", "task-1", None)
    assert ctx.jobs.claim(job_id, "perception", "task-1") is not None  # the redelivery
    assert ctx.jobs.claim(job_id, "perception", "task-2") is None  # nobody else


def test_a_plugin_that_cannot_be_imported_fails_the_job_with_its_code(
        tmp_path: Path, bundle_zip: Path, plugins: None) -> None:
    ctx, job_id = _job(tmp_path, bundle_zip, "pl_broken_import:factory")
    assert run_phase(ctx, job_id, "perception", "task-1") == "failed (config.bad_perception)"
    job = ctx.jobs.get(job_id)
    assert job is not None and job.state == "failed"
    assert job.error_code == "config.bad_perception"
