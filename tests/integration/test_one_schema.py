"""One schema (``hdmap.store.schema``): SQLite built from it and PostGIS migrated by Alembic
have the same tables and, table by table, the same columns (names, nullability, primary
key, a type family); a PointZ on PostGIS is its three REAL columns on SQLite. A version 1
SQLite file, upgraded, is the same as a new one, column for column and index for index."""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Any

import pytest
from geoalchemy2 import Geometry
from sqlalchemy import create_engine, inspect
from sqlalchemy.dialects import postgresql

from hdmap.store.postgis import make_engine
from hdmap.store.schema import SERVICE_TABLES, metadata
from hdmap.store.sqlite import DDL, SqliteMapStore
from hdmap.store.sqlite_schema import point_columns

pytestmark = pytest.mark.integration

# a database type's family, by the name each dialect reflects it under
FAMILIES = {"VARCHAR": "text", "TEXT": "text", "JSONB": "text", "JSON": "text",
            "BIGINT": "integer", "INTEGER": "integer", "BOOLEAN": "integer",
            "DOUBLE PRECISION": "real", "FLOAT": "real", "REAL": "real",
            "BYTEA": "blob", "BLOB": "blob", "TIMESTAMP": "timestamp", "DATETIME": "timestamp"}
OWN = {"meta", "alembic_version", "spatial_ref_sys"}  # each backend's bookkeeping


def family(t: Any) -> str:
    name = type(t).__name__.upper() if not isinstance(t, postgresql.DOUBLE_PRECISION) \
        else "DOUBLE PRECISION"
    name = {"STRING": "VARCHAR", "NULLTYPE": "?"}.get(name, name)
    return FAMILIES.get(name, FAMILIES.get(str(t).split("(")[0].upper(), f"? {t}"))


def shape(url: Any) -> dict[str, set[tuple[str, str, bool, bool]]]:
    """Per table: (column, family, nullable, in the primary key), PointZ columns expanded
    to their SQLite names (lat, lon, h: real, the column's nullability)."""
    insp = inspect(url)
    out = {}
    for table in sorted(set(insp.get_table_names()) - OWN):
        pk = set(insp.get_pk_constraint(table)["constrained_columns"])
        cols: set[tuple[str, str, bool, bool]] = set()
        for c in insp.get_columns(table):
            if isinstance(c["type"], Geometry):
                model = metadata.tables[table].c[c["name"]]
                cols |= {(n, "real", bool(c["nullable"]), False) for n in point_columns(model)}
            else:
                cols.add((c["name"], family(c["type"]), bool(c["nullable"]) and c["name"]
                          not in pk, c["name"] in pk))
        out[table] = cols
    return out


def sqlite_built(path: Path) -> dict[str, set[tuple[str, str, bool, bool]]]:
    SqliteMapStore(path)  # the map tables, generated
    eng = create_engine(f"sqlite:///{path}")
    metadata.create_all(eng, tables=[metadata.tables[t] for t in SERVICE_TABLES])  # as db.py
    return shape(eng)


def differences(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    out = [f"table {t} only on {'PostGIS' if t in a else 'SQLite'}" for t in sorted(
        set(a) ^ set(b))]
    for t in sorted(set(a) & set(b)):
        out += [f"{t}: PostGIS {c}" for c in sorted(a[t] - b[t])]
        out += [f"{t}: SQLite {c}" for c in sorted(b[t] - a[t])]
    return out


def test_sqlite_from_the_schema_is_the_migrated_postgis(pg_url: str, tmp_path: Path) -> None:
    pg = shape(make_engine(pg_url))
    lite = sqlite_built(tmp_path / "map.sqlite")
    assert set(pg) >= {"map_objects", "map_changes", "change_proposals", "jobs", "api_keys"}
    assert differences(pg, lite) == []
    # the comparison itself sees a difference: a column the file lacks, one it has more
    with sqlite3.connect(tmp_path / "map.sqlite") as c:
        c.execute("ALTER TABLE map_objects DROP COLUMN existence_llr")
        c.execute("ALTER TABLE candidates ADD COLUMN stray INTEGER")
    eng = create_engine(f"sqlite:///{tmp_path / 'map.sqlite'}")
    assert differences(pg, shape(eng)) == [
        "candidates: SQLite ('stray', 'integer', True, False)",
        "map_objects: PostGIS ('existence_llr', 'real', False, False)"]


def indexes(path: Path) -> list[tuple[str, str, list[str]]]:
    with sqlite3.connect(path) as c:
        names = c.execute("SELECT name, tbl_name FROM sqlite_master WHERE type = 'index' AND "
                          "sql IS NOT NULL ORDER BY name").fetchall()
        return [(n, t, [r[2] for r in c.execute(f"PRAGMA index_info({n})")]) for n, t in names]


def test_an_upgraded_version_1_file_is_a_new_file(tmp_path: Path) -> None:
    old = tmp_path / "old.sqlite"
    with sqlite3.connect(old) as c:
        c.executescript(DDL)
        c.execute("INSERT INTO meta VALUES ('schema_version', '1')")
        c.execute("INSERT INTO observations VALUES ('o', 's', '{\"cls\": \"cone\", \"t_ns\": 7, "
                  "\"llh\": [51.0, -114.0, 1.5]}')")
    SqliteMapStore(old)
    SqliteMapStore(tmp_path / "new.sqlite")
    a, b = (shape(create_engine(f"sqlite:///{p}")) for p in (old, tmp_path / "new.sqlite"))
    assert differences(a, b) == []
    assert indexes(old) == indexes(tmp_path / "new.sqlite")
    with sqlite3.connect(old) as c:  # the new columns filled from what the row kept
        assert c.execute("SELECT cls, lat, lon, h, t_ns FROM observations").fetchall() == [
            ("cone", 51.0, -114.0, 1.5, 7)]


def test_the_history_s_place_index_leaves_the_keeps_out_on_both(pg_url: str,
                                                                tmp_path: Path) -> None:
    """``ix_map_changes_geom`` is partial (``kind <> 'keep'``) on a migrated PostGIS, on a
    new SQLite file and on a file made before it (its full index replaced on open); the
    changes query without keeps uses it on SQLite."""
    from sqlalchemy import text

    with make_engine(pg_url).connect() as c:
        pg_def = c.execute(text("SELECT indexdef FROM pg_indexes WHERE indexname = "
                                "'ix_map_changes_geom'")).scalar_one()
    assert "gist" in pg_def and "WHERE" in pg_def and "'keep'" in pg_def
    new, old = tmp_path / "new.sqlite", tmp_path / "old.sqlite"
    SqliteMapStore(new)
    SqliteMapStore(old)
    with sqlite3.connect(old) as c:  # as a version 7 file had it: the full index
        c.execute("DROP INDEX ix_map_changes_geom")
        c.execute("CREATE INDEX ix_map_changes_geom ON map_changes (lat, lon)")
        c.execute("UPDATE meta SET value = '7' WHERE key = 'schema_version'")
    SqliteMapStore(old)
    for path in (new, old):
        with sqlite3.connect(path) as c:
            sql = c.execute("SELECT sql FROM sqlite_master WHERE name = "
                            "'ix_map_changes_geom'").fetchone()[0]
            assert "WHERE kind <> 'keep'" in sql, (path, sql)
            plan = " ".join(str(r[3]) for r in c.execute(
                "EXPLAIN QUERY PLAN SELECT change_id FROM map_changes c WHERE c.lat BETWEEN 1 "
                "AND 2 AND c.lon BETWEEN 1 AND 2 AND c.kind <> 'keep'"))
            assert "ix_map_changes_geom" in plan, plan
    assert indexes(old) == indexes(new)
