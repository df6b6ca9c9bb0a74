"""``hdmap db upgrade``: PostGIS through Alembic (``hdmap/migrations/``, in the package),
SQLite through its own versioned schema (``hdmap.store.sqlite``)."""

from __future__ import annotations

import os
from importlib.resources import files
from pathlib import Path

from alembic import command
from alembic.config import Config
from sqlalchemy import text

from hdmap.store.sql import make_engine


def migrations_dir() -> Path:
    """The Alembic script folder: ``HDMAP_MIGRATIONS_DIR``, else ``hdmap.migrations`` as
    installed (a folder of the installed package: the wheel ships it)."""
    env = os.environ.get("HDMAP_MIGRATIONS_DIR")
    if env:
        return Path(env)
    return Path(str(files("hdmap.migrations")))


def alembic_config(url: str) -> Config:
    cfg = Config()
    cfg.set_main_option("script_location", str(migrations_dir()))
    cfg.attributes["url"] = url
    return cfg


def is_postgres(url: str) -> bool:
    return url.startswith(("postgresql://", "postgresql+psycopg://", "postgres://"))


def upgrade(url: str, revision: str = "head") -> str:
    """Bring the map database at ``url`` (PostgreSQL URL or SQLite file path) to ``revision``;
    returns the revision now current."""
    if not is_postgres(url):
        from hdmap.store.sqlite import SqliteMapStore

        return f"sqlite schema {SqliteMapStore(url).schema_version()}"
    with make_engine(url).begin() as conn:
        conn.execute(text("CREATE EXTENSION IF NOT EXISTS postgis"))
    command.upgrade(alembic_config(url), revision)
    return current(url)


def current(url: str) -> str:
    with make_engine(url).connect() as conn:
        row = conn.execute(text("SELECT version_num FROM alembic_version")).first()
    return str(row[0]) if row else ""
