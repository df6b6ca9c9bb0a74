"""Real services for the integration tests: a fresh PostGIS database (migrated with Alembic)
per test session, and map stores of every backend."""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import text

from hdmap.store.migrate import upgrade
from hdmap.store.open import MapRepository, open_store
from hdmap.store.postgis import make_engine

ADMIN_URL = os.environ.get("HDMAP_TEST_PG", "postgresql://postgres@127.0.0.1:5432/postgres")
TABLES = ("map_changes", "map_revisions", "observations", "session_evidence", "candidates",
          "map_objects", "jobs", "sessions", "uploads", "change_proposals", "api_keys")


@pytest.fixture(scope="session")
def pg_url() -> Iterator[str]:
    name = f"hdmap_test_{uuid.uuid4().hex[:10]}"
    admin = make_engine(ADMIN_URL).execution_options(isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(text(f'CREATE DATABASE "{name}"'))
    url = ADMIN_URL.rsplit("/", 1)[0] + "/" + name
    try:
        upgrade(url)
        yield url
    finally:
        with admin.connect() as c:
            c.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


def empty_pg(url: str) -> None:
    with make_engine(url).begin() as c:
        c.execute(text("TRUNCATE " + ", ".join(TABLES) + " RESTART IDENTITY CASCADE"))


@pytest.fixture(params=["memory", "sqlite", "postgis"])
def store_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    if request.param == "memory":
        return "memory"
    if request.param == "sqlite":
        return str(tmp_path / "map.sqlite")
    url: str = request.getfixturevalue("pg_url")
    empty_pg(url)
    return url


@pytest.fixture
def store(store_url: str) -> MapRepository:
    return open_store(store_url)
