"""Small helpers shared by tests: editing CSV cells of a bundle; a real ``hdmap serve``."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx

from tests.integration.stack import free_port


@contextmanager
def hdmap_serve(data_dir: Path, env: Mapping[str, str], wait_s: float = 30.0) -> Iterator[str]:
    """``hdmap serve`` (uvicorn, no workers) on a free loopback port over ``data_dir``, its
    base URL once ``/healthz`` answers 200; stopped (terminate, then kill) when the block
    ends. A server that exits before answering raises with its stderr."""
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "hdmap", "serve", "--host", "127.0.0.1",
                             "--port", str(port), "--workers", "0", "--data-dir", str(data_dir)],
                            env=dict(env), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + wait_s
        while True:
            try:
                if httpx.get(base + "/healthz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if proc.poll() is not None:
                raise RuntimeError(proc.stderr.read().decode() if proc.stderr else "exited")
            if time.monotonic() > deadline:
                raise RuntimeError(f"hdmap serve did not answer /healthz in {wait_s:.0f} s")
            time.sleep(0.1)
        yield base
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


def edit_csv(path: Path, row: int, column: str, value: str) -> None:
    """Set data row ``row`` (0-based, header excluded) of ``column`` to ``value``."""
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[row + 1].split(",")
    cells[header.index(column)] = value
    lines[row + 1] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")


def drop_rows(path: Path, rows: range) -> None:
    lines = path.read_text().splitlines()
    keep = [line for i, line in enumerate(lines) if i == 0 or (i - 1) not in rows]
    path.write_text("\n".join(keep) + "\n")


def edit_json(path: Path, **changes: Any) -> None:
    doc = json.loads(path.read_text())
    for key, value in changes.items():
        target = doc
        *parents, leaf = key.split("__")
        for p in parents:
            target = target[p]
        if value is None:
            target.pop(leaf, None)
        else:
            target[leaf] = value
    path.write_text(json.dumps(doc))
