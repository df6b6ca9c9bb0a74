"""The service as real processes for the tests: ``hdmap serve`` (uvicorn) and ``hdmap
worker`` (Celery, prefork), on the embedded default or on PostGIS + Redis + moto's S3 server;
plus a TCP proxy that can cut connections (a flaky mobile link)."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
import uuid
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
from sqlalchemy import text

REPO = Path(__file__).resolve().parents[2]
HDMAP = [sys.executable, "-m", "hdmap"]
FAST = {"HDMAP_JOB_HEARTBEAT_S": "1", "HDMAP_JOB_STALE_S": "8", "HDMAP_REAPER_INTERVAL_S": "2",
        "HDMAP_JOB_PUBLISH_GRACE_S": "20", "HDMAP_S3_MULTIPART_MB": "5",
        "HDMAP_RATE_LIMIT_PER_MINUTE": "100000", "HDMAP_LOG_LEVEL": "warning"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_http(url: str, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            urllib.request.urlopen(url, timeout=1)
            return
        except OSError:
            time.sleep(0.2)
    raise TimeoutError(f"{url} did not answer in {timeout_s} s")


@contextmanager
def moto_server() -> Iterator[str]:
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p",
                             str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_http(url + "/moto-api/")
        yield url
    finally:
        proc.terminate()
        proc.wait(timeout=10)


@contextmanager
def fresh_pg(admin_url: str) -> Iterator[str]:
    from hdmap.store.migrate import upgrade
    from hdmap.store.postgis import make_engine

    name = f"hdmap_svc_{uuid.uuid4().hex[:10]}"
    admin = make_engine(admin_url).execution_options(isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(text(f'CREATE DATABASE "{name}"'))
    url = admin_url.rsplit("/", 1)[0] + "/" + name
    try:
        upgrade(url)
        yield url
    finally:
        with admin.connect() as c:
            c.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


@dataclass
class Stack:
    env: dict[str, str]
    data_dir: Path
    url: str = ""
    api: subprocess.Popen[bytes] | None = None
    workers: list[subprocess.Popen[bytes]] = field(default_factory=list)
    keys: dict[str, str] = field(default_factory=dict)

    def start_api(self) -> None:
        port = free_port()
        self.url = f"http://127.0.0.1:{port}"
        log = (self.data_dir / "api.log").open("ab")
        self.api = subprocess.Popen([*HDMAP, "serve", "--port", str(port), "--workers", "0"],
                                    env=self.env, cwd=REPO, stdout=log, stderr=log)
        wait_http(self.url + "/healthz")

    def start_worker(self, queues: str = "perception,mapping",
                     concurrency: int = 1) -> subprocess.Popen[bytes]:
        log = (self.data_dir / f"worker-{len(self.workers)}.log").open("ab")
        p = subprocess.Popen([*HDMAP, "worker", "--queues", queues, "--concurrency",
                              str(concurrency), "--loglevel", "info"],
                             env=self.env, cwd=REPO, stdout=log, stderr=log,
                             start_new_session=True)
        self.workers.append(p)
        return p

    def key(self, role: str, device_id: str | None = None) -> str:
        """A key of ``role``, written straight into the service database the server uses
        (``hdmap keys create`` does the same; a subprocess per key is slow)."""
        name = f"{role}:{device_id}"
        if name not in self.keys:
            from hdmap.config import Settings
            from hdmap.service.db import open_engine
            from hdmap.service.keys import create_key

            fields = {k[6:].lower(): v for k, v in self.env.items() if k.startswith("HDMAP_")
                      and k[6:].lower() in ("data_dir", "map_url", "database_url")}
            engine = open_engine(Settings(**fields).service_db_url())  # type: ignore[arg-type]
            try:
                self.keys[name] = create_key(engine, role, name, device_id)[1]
            finally:
                engine.dispose()
        return self.keys[name]

    def client(self, role: str = "admin", device_id: str | None = None) -> httpx.Client:
        return httpx.Client(base_url=self.url + "/v1", timeout=60, headers={
            "Authorization": f"Bearer {self.key(role, device_id)}"})

    def wait_job(self, job_id: str, timeout_s: float = 240.0,
                 states: tuple[str, ...] = ("succeeded", "failed", "cancelled")
                 ) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        with self.client() as c:
            while time.monotonic() < deadline:
                job: dict[str, Any] = c.get(f"/jobs/{job_id}").json()
                if job["state"] in states:
                    return job
                time.sleep(0.5)
        raise TimeoutError(f"job {job_id} still {job['state']} after {timeout_s} s: "
                           f"{self.logs()}")

    def logs(self) -> str:
        out = []
        for f in sorted(self.data_dir.glob("*.log")):
            out.append(f"--- {f.name}\n" + f.read_text(errors="replace")[-3000:])
        return "\n".join(out)

    def stop(self) -> None:
        for p in [*self.workers, *([self.api] if self.api else [])]:
            if p.poll() is None:
                with suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGTERM) if p in self.workers else p.terminate()
        for p in [*self.workers, *([self.api] if self.api else [])]:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                with suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL) if p in self.workers else p.kill()


@contextmanager
def stack(data_dir: Path, env: dict[str, str] | None = None, workers: int = 1
          ) -> Iterator[Stack]:
    base = {k: v for k, v in os.environ.items() if not k.startswith("HDMAP_")}
    full = {**base, **FAST, "HDMAP_DATA_DIR": str(data_dir),
            "HDMAP_MODELS_DIR": str(REPO / "models"),
            # this checkout's code, also where the installed hdmap is another's (a worktree)
            "PYTHONPATH": os.pathsep.join([str(REPO / "src"), str(REPO)]),
            **(env or {})}
    data_dir.mkdir(parents=True, exist_ok=True)
    s = Stack(full, data_dir)
    try:
        s.start_api()
        for _ in range(workers):
            s.start_worker()
        yield s
    finally:
        s.stop()


class CuttingProxy:
    """A TCP proxy to ``target_port``; ``cut_after(n)`` makes it drop, abruptly, whichever
    connection carries the ``n``-th byte sent upstream from now (a mobile link dying
    mid-PATCH)."""

    def __init__(self, target_port: int) -> None:
        self.target = target_port
        self.port = free_port()
        self._cut_at: int | None = None
        self.cuts = 0
        self.delay_s = 0.0  # a slow link: sleep after each forwarded read
        self._lock = threading.Lock()
        self._sock = socket.create_server(("127.0.0.1", self.port))
        self._stop = threading.Event()
        threading.Thread(target=self._accept, daemon=True).start()

    def cut_after(self, n: int) -> None:
        self._cut_at = n

    def close(self) -> None:
        self._stop.set()
        self._sock.close()

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                client, _ = self._sock.accept()
            except OSError:
                return
            threading.Thread(target=self._pipe, args=(client,), daemon=True).start()

    def _pipe(self, client: socket.socket) -> None:
        upstream = socket.create_connection(("127.0.0.1", self.target))

        def down() -> None:
            try:
                while data := upstream.recv(65536):
                    client.sendall(data)
            except OSError:
                return
            finally:
                with _quiet():
                    client.shutdown(socket.SHUT_WR)

        threading.Thread(target=down, daemon=True).start()
        try:
            while data := client.recv(65536):
                with self._lock:
                    budget = self._cut_at
                    if budget is not None:
                        self._cut_at = budget - len(data) if len(data) < budget else None
                if budget is not None and len(data) >= budget:
                    upstream.sendall(data[:budget])
                    self.cuts += 1
                    client.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER,
                                      b"\x01\x00\x00\x00\x00\x00\x00\x00")
                    break
                upstream.sendall(data)
                if self.delay_s:
                    time.sleep(self.delay_s)
        except OSError:
            return
        finally:
            for s in (client, upstream):  # shutdown first: it wakes the other thread's recv
                with _quiet():
                    s.shutdown(socket.SHUT_RDWR)
                with _quiet():
                    s.close()


@contextmanager
def _quiet() -> Iterator[None]:
    try:
        yield
    except OSError:
        return


def zip_dir(src: Path, out: Path) -> Path:
    return Path(shutil.make_archive(str(out.with_suffix("")), "zip", src))
