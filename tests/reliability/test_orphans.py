"""Workers die with their ``serve`` (issue 29): ``hdmap serve`` SIGKILLed (the OOM killer, a
supervisor) takes its embedded worker and that worker's pool child with it, within seconds,
through ``PR_SET_PDEATHSIG`` and a parent watch (:mod:`hdmap.service.lifeline`); and a
worker's main process SIGKILLed takes its pool child. Before, both were left running with
parent 1, consuming the broker of a data directory nobody served."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from tests.integration.stack import HDMAP, REPO, free_port, wait_http
from tests.reliability.procs import children, wait_children

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]


def _alive(pid: int) -> bool:
    """Running (a zombie nobody has reaped yet is dead)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _gone(pids: list[int], timeout_s: float) -> list[int]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.1)
    return [p for p in pids if _alive(p)]


def _serve(tmp_path: Path) -> tuple[subprocess.Popen[bytes], int, int]:
    """``hdmap serve`` with its one embedded worker, once the worker's pool child is up:
    (serve, worker main, pool child)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("HDMAP_")}
    env["HDMAP_DATA_DIR"] = str(tmp_path / "data")
    port = free_port()
    log = (tmp_path / "serve.log").open("ab")
    serve = subprocess.Popen([*HDMAP, "serve", "--port", str(port)], env=env, cwd=REPO,
                             stdout=log, stderr=log)
    wait_http(f"http://127.0.0.1:{port}/healthz")
    (worker,) = wait_children(serve.pid, 1, timeout_s=60)
    (child,) = wait_children(worker, 1, timeout_s=90)
    return serve, worker, child


def test_serve_killed_takes_its_worker_and_pool_child(tmp_path: Path) -> None:
    serve, worker, child = _serve(tmp_path)
    try:
        time.sleep(1.0)  # past the pool child's start-up (its guards are set in its init)
        serve.send_signal(signal.SIGKILL)
        serve.wait(10)
        left = _gone([worker, child], timeout_s=20)
        assert left == [], f"still running after serve was killed: {left}"
    finally:
        for pid in (worker, child):
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


def test_worker_killed_takes_its_pool_child(tmp_path: Path) -> None:
    serve, worker, child = _serve(tmp_path)
    try:
        time.sleep(1.0)
        os.kill(worker, signal.SIGKILL)
        assert _gone([worker, child], timeout_s=10) == []
        assert serve.poll() is None  # the API goes on (its workers are gone, not it)
        assert children(serve.pid) == []
    finally:
        serve.send_signal(signal.SIGTERM)
        serve.wait(30)
        for pid in (worker, child):
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
