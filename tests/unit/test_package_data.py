"""The Alembic migrations ship inside the package (found through importlib.resources, listed
in the wheel's package data), not beside the source tree."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

import hdmap
from hdmap.store.migrate import migrations_dir

REPO = Path(__file__).resolve().parents[2]


def test_migrations_are_in_the_package(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("HDMAP_MIGRATIONS_DIR", raising=False)
    found = migrations_dir()
    assert found.resolve().is_relative_to(Path(hdmap.__file__).resolve().parent)
    assert (found / "env.py").is_file() and (found / "script.py.mako").is_file()
    assert sorted(p.name for p in (found / "versions").glob("0*.py"))


def test_migrations_are_package_data() -> None:
    data = tomllib.loads((REPO / "pyproject.toml").read_text())
    listed = data["tool"]["setuptools"]["package-data"]["hdmap"]
    assert {"migrations/script.py.mako", "migrations/versions/*.py"} <= set(listed)


def test_every_served_page_file_is_package_data() -> None:
    """A file the collector or the viewer serves but the wheel leaves out answers 500 once
    installed from the wheel (the editable install hides it)."""
    from fnmatch import fnmatchcase

    from hdmap.collect import STATIC_FILES as COLLECT_FILES

    data = tomllib.loads((REPO / "pyproject.toml").read_text())
    listed = data["tool"]["setuptools"]["package-data"]["hdmap"]
    served = [f"collect/static/{n}" for n in [*COLLECT_FILES, "collect.html", "sw.js",
                                             "manifest.webmanifest"]]
    viewer = REPO / "src" / "hdmap" / "viewer" / "static"
    served += [f"viewer/{p.relative_to(viewer.parent)}" for p in viewer.rglob("*")
               if p.is_file()]
    missing = [f for f in served if not any(fnmatchcase(f, g) for g in listed)]
    assert not missing, missing
