"""The house's arrows (docs/architecture.md): ``lint-imports`` checks the import-linter
contracts in pyproject.toml (faces -> service -> pipeline -> perception / store -> ports ->
mapping / bundle -> geo; the lab imported by no shipped module; mapping and geo free of
adapters). A new upward import or a circle across rooms fails here."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_import_contracts_kept() -> None:
    exe = Path(sys.executable).parent / "lint-imports"
    assert exe.exists(), "install the dev extra (import-linter)"
    r = subprocess.run([str(exe), "--no-cache"], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_few_modules_at_the_package_root() -> None:
    root = sorted(p.name for p in (REPO / "src" / "hdmap").glob("*.py"))
    assert len(root) <= 12, root
