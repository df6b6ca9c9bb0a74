from __future__ import annotations

import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "tests" / "data" / "example_bundle"
REAL = REPO.parent / "shared" / "data" / "real"


@pytest.fixture
def bundle(tmp_path: Path) -> Path:
    """A fresh, writable copy of the example bundle."""
    out = tmp_path / "bundle"
    shutil.copytree(EXAMPLE, out)
    return out


@pytest.fixture(scope="session")
def real_data() -> Path:
    if not REAL.exists():
        pytest.fail(f"shared real data missing at {REAL}; CI lays ../shared beside the repo")
    return REAL
