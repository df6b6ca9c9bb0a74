"""Real services for the integration tests: a fresh PostGIS database (migrated with Alembic)
per test session, and map stores of every backend."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import text

from hdmap.store.open import MapRepository, open_store
from hdmap.store.postgis import make_engine

ADMIN_URL = os.environ.get("HDMAP_TEST_PG", "postgresql://postgres@127.0.0.1:5432/postgres")
TABLES = ("map_changes", "map_revisions", "observations", "session_evidence", "candidates",
          "map_objects", "jobs", "sessions", "uploads", "change_proposals", "api_keys",
          "matched_confidences", "engine_state", "facing_cache", "object_sessions")


@pytest.fixture(scope="session")
def pg_url() -> Iterator[str]:
    from tests.integration.stack import fresh_pg

    with fresh_pg(ADMIN_URL) as url:
        yield url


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
