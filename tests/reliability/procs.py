"""Real processes to break, for the fault and concurrency tests: our own ``redis-server`` (AOF
on, a free port) and our own PostgreSQL cluster (``initdb`` + ``pg_ctl``, a free port) that
may be restarted without touching the shared services on 6379 and 5432; an HTTP fault proxy
in front of an S3 server (pass, answer 500, or stall); Celery pool children found from
``/proc``; simulated drives zipped for upload."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from tests.integration.stack import free_port

# the newest server installed (Debian keeps each major under /usr/lib/postgresql/N)
PG_BIN = max(Path("/usr/lib/postgresql").glob("*/bin"), key=lambda p: int(p.parent.name)
             if p.parent.name.isdigit() else 0, default=Path("/usr/bin"))


def children(pid: int) -> list[int]:
    """The live child processes of ``pid`` (from ``/proc``; no psutil needed)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # gone meanwhile
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(stat.parent.name))
    return sorted(out)


def wait_children(pid: int, n: int = 1, timeout_s: float = 60.0) -> list[int]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        kids = children(pid)
        if len(kids) >= n:
            return kids
        time.sleep(0.1)
    raise TimeoutError(f"process {pid} has no {n} children after {timeout_s} s")


def wait_port(port: int, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with suppress(OSError), socket.create_connection(("127.0.0.1", port), timeout=1):
            return
        time.sleep(0.1)
    raise TimeoutError(f"nothing listens on {port} after {timeout_s} s")


@dataclass
class OwnRedis:
    """A ``redis-server`` of our own with the append-only file on (as compose runs it)."""

    port: int
    dir: Path
    proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> None:
        log = (self.dir / "redis.log").open("ab")
        self.proc = subprocess.Popen(
            ["redis-server", "--port", str(self.port), "--bind", "127.0.0.1",
             "--appendonly", "yes", "--appendfsync", "always", "--save", "",
             "--dir", str(self.dir)], stdout=log, stderr=log)
        wait_port(self.port)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()  # SIGTERM: redis flushes the AOF and exits
            self.proc.wait(timeout=20)

    def restart(self, down_s: float = 0.0) -> None:
        self.stop()
        time.sleep(down_s)
        self.start()


@contextmanager
def own_redis() -> Iterator[OwnRedis]:
    d = Path(tempfile.mkdtemp(prefix="hdmap-redis-"))
    r = OwnRedis(free_port(), d)
    r.start()
    try:
        yield r
    finally:
        r.stop()
        shutil.rmtree(d, ignore_errors=True)


@dataclass
class OwnPostgres:
    """A PostgreSQL cluster of our own (run as the ``postgres`` user when we are root),
    trust auth on 127.0.0.1, with PostGIS available from the system's extension files."""

    port: int
    dir: Path

    @property
    def admin_url(self) -> str:
        return f"postgresql://postgres@127.0.0.1:{self.port}/postgres"

    def _run(self, *args: str) -> None:
        cmd = [str(PG_BIN / args[0]), *args[1:]]
        if os.geteuid() == 0:
            cmd = ["runuser", "-u", "postgres", "--", *cmd]
        subprocess.run(cmd, check=True, capture_output=True, timeout=120)

    def init(self) -> None:
        self._run("initdb", "-D", str(self.dir / "data"), "-U", "postgres",
                  "--auth=trust", "-E", "UTF8", "--no-sync")

    def ctl(self, action: Literal["start", "stop", "restart"]) -> None:
        opts = (f"-p {self.port} -c listen_addresses=127.0.0.1 -k {self.dir} "
                "-c fsync=off -c max_connections=200")
        args = ["pg_ctl", "-D", str(self.dir / "data"), "-l", str(self.dir / "pg.log"),
                "-w", "-t", "60"]
        if action != "stop":
            args += ["-o", opts]
        args += ["-m", "fast", action] if action != "start" else [action]
        self._run(*args)


@contextmanager
def own_postgres() -> Iterator[OwnPostgres]:
    d = Path(tempfile.mkdtemp(prefix="hdmap-pg-"))
    if os.geteuid() == 0:
        shutil.chown(d, "postgres", "postgres")
    pg = OwnPostgres(free_port(), d)
    pg.init()
    pg.ctl("start")
    try:
        yield pg
    finally:
        with suppress(subprocess.CalledProcessError):
            pg.ctl("stop")
        shutil.rmtree(d, ignore_errors=True)


_S3_500 = (b"<?xml version=\"1.0\" encoding=\"UTF-8\"?><Error><Code>InternalError</Code>"
           b"<Message>We encountered an internal error. Please try again.</Message></Error>")


class FaultProxy:
    """An HTTP/1.1 proxy in front of ``target_port`` (moto's S3 server). ``mode``:
    ``pass`` forwards; ``error`` answers every request ``500 InternalError`` (S3's own body);
    ``stall`` reads the request and never answers. A mode holds for connections opened after
    it is set (and for a passing connection's next request: it is checked per request);
    ``methods`` limits it to requests of those methods (``{b"PATCH"}``)."""

    def __init__(self, target_port: int) -> None:
        self.target = target_port
        self.port = free_port()
        self.mode: Literal["pass", "error", "stall"] = "pass"
        self.methods: set[bytes] | None = None  # the mode's methods (None: all); others pass
        self.requests: dict[str, int] = {"pass": 0, "error": 0, "stall": 0}
        self._sock = socket.create_server(("127.0.0.1", self.port))
        self._stop = threading.Event()
        threading.Thread(target=self._accept, daemon=True).start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def close(self) -> None:
        self._stop.set()
        self._sock.close()

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                client, _ = self._sock.accept()
            except OSError:
                return
            threading.Thread(target=self._serve, args=(client,), daemon=True).start()

    def _serve(self, client: socket.socket) -> None:
        upstream: socket.socket | None = None
        buf = b""
        try:
            while True:
                while b"\r\n\r\n" not in buf:
                    data = client.recv(65536)
                    if not data:
                        return
                    buf += data
                head, _, rest = buf.partition(b"\r\n\r\n")
                length, lines = 0, []
                for line in head.split(b"\r\n"):
                    name, _, value = line.partition(b":")
                    key = name.strip().lower()
                    if key == b"content-length":
                        length = int(value.strip())
                    if key == b"expect" and self.mode == "pass":
                        client.sendall(b"HTTP/1.1 100 Continue\r\n\r\n")
                        continue  # answered here; upstream gets the body at once
                    lines.append(line)
                head = b"\r\n".join(lines)
                while len(rest) < length:
                    data = client.recv(65536)
                    if not data:
                        return
                    rest += data
                body, buf = rest[:length], rest[length:]
                mode = self.mode if self.methods is None or head.split(b" ", 1)[0] in \
                    self.methods else "pass"
                self.requests[mode] += 1
                if mode == "stall":
                    while not self._stop.is_set() and client.recv(65536):
                        pass
                    return
                if mode == "error":
                    client.sendall(b"HTTP/1.1 500 Internal Server Error\r\n"
                                   b"Content-Type: application/xml\r\n"
                                   b"Content-Length: " + str(len(_S3_500)).encode() +
                                   b"\r\n\r\n" + _S3_500)
                    continue
                if upstream is None:
                    upstream = socket.create_connection(("127.0.0.1", self.target))
                upstream.sendall(head + b"\r\n\r\n" + body)
                self._relay_response(upstream, client, head.startswith(b"HEAD "))
        except OSError:
            return
        finally:
            for s in (client, upstream):
                if s is not None:
                    with suppress(OSError):
                        s.close()

    @staticmethod
    def _relay_response(upstream: socket.socket, client: socket.socket, head_only: bool) -> None:
        """One response, relayed whole (moto answers with Content-Length, or closes)."""
        buf = b""
        while b"\r\n\r\n" not in buf:
            data = upstream.recv(65536)
            if not data:
                raise OSError("upstream closed")
            buf += data
        head, _, rest = buf.partition(b"\r\n\r\n")
        length: int | None = None
        for line in head.split(b"\r\n")[1:]:
            name, _, value = line.partition(b":")
            if name.strip().lower() == b"content-length":
                length = int(value.strip())
        status = int(head.split(b" ", 2)[1])
        if head_only or status in (204, 304) or 100 <= status < 200:
            length = 0
        client.sendall(head + b"\r\n\r\n")
        if length is None:  # read to close
            client.sendall(rest)
            while data := upstream.recv(65536):
                client.sendall(data)
            raise OSError("upstream closed after the body")
        sent = min(len(rest), length)
        client.sendall(rest[:sent])
        while sent < length:
            data = upstream.recv(min(65536, length - sent))
            if not data:
                raise OSError("upstream closed mid-body")
            client.sendall(data)
            sent += len(data)
