"""Small helpers shared by tests: editing CSV cells of a bundle."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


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
