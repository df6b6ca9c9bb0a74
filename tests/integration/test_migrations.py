"""Alembic: the migrations build exactly the models (autogenerate finds no difference), and
downgrade / upgrade round-trip on a fresh PostGIS database."""

from __future__ import annotations

from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect

from hdmap.store.migrate import alembic_config, current
from hdmap.store.postgis import make_engine
from hdmap.store.schema import metadata


def _diff(url: str) -> list[object]:
    import importlib.util

    from hdmap.store.migrate import migrations_dir

    spec = importlib.util.spec_from_file_location("hdmap_migrations_filters",
                                                  migrations_dir() / "filters.py")
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    with make_engine(url).connect() as conn:
        ctx = MigrationContext.configure(conn, opts={"include_object": mod.include_object,
                                                     "compare_type": True})
        return list(compare_metadata(ctx, metadata))


def test_models_and_migrations_agree(pg_url: str) -> None:
    from alembic.script import ScriptDirectory

    assert current(pg_url) == ScriptDirectory.from_config(alembic_config(pg_url)).get_current_head()
    assert _diff(pg_url) == []


def test_downgrade_and_upgrade_again(pg_url: str) -> None:
    cfg = alembic_config(pg_url)
    command.downgrade(cfg, "base")
    tables = set(inspect(make_engine(pg_url)).get_table_names())
    assert "map_objects" not in tables
    command.upgrade(cfg, "head")
    assert {"map_objects", "jobs", "session_evidence", "api_keys"} <= set(
        inspect(make_engine(pg_url)).get_table_names())
    assert _diff(pg_url) == []


def test_0008_moves_the_session_lists_to_rows_and_back(pg_url: str) -> None:
    from sqlalchemy import text

    from hdmap.store.open import open_store
    from tests.integration.conftest import empty_pg

    empty_pg(pg_url)
    cfg = alembic_config(pg_url)
    command.downgrade(cfg, "0007")
    try:
        with make_engine(pg_url).begin() as c:
            c.execute(text(
                "INSERT INTO map_objects (object_id, cls, geom, source, attributes, status, "
                "support, misses, revision, seen_by, missed_by) VALUES ('p', 'post', "
                "ST_GeomFromEWKT('SRID=4326;POINT Z (-114 51 1)'), 'survey', '{}', 'active', "
                "2, 1, 0, '[\"s1\", \"s2\"]', '[\"s3\"]')"))
        command.upgrade(cfg, "head")
        (o,) = open_store(pg_url).all_objects()
        assert (o.seen_by, o.missed_by) == ({"s1", "s2"}, {"s3"})
        command.downgrade(cfg, "0007")
        with make_engine(pg_url).begin() as c:
            row = c.execute(text("SELECT seen_by, missed_by FROM map_objects")).one()
        assert (row[0], row[1]) == (["s1", "s2"], ["s3"])
    finally:
        command.upgrade(cfg, "head")
        empty_pg(pg_url)
