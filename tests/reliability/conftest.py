"""Fixtures the reliability tests share: one API server (no worker) for the OpenAPI and
fuzzing tests, started once per run, and where the schemathesis command lives."""

from __future__ import annotations

import shutil
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.integration.stack import Stack, stack


@pytest.fixture(scope="session")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    """A real ``hdmap serve`` without workers (schemathesis and the fuzz runs need no jobs)."""
    with stack(tmp_path_factory.mktemp("api-only"), workers=0) as s:
        yield s


def schemathesis_exe() -> str:
    """The venv's schemathesis (beside this interpreter), else the one on PATH."""
    return shutil.which("schemathesis", path=str(Path(sys.executable).parent)) or "schemathesis"
