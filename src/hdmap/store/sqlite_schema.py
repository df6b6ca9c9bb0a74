"""The SQLite store's DDL, generated from :mod:`hdmap.store.schema` (the only place the schema
is written): the map tables (all but :data:`~hdmap.store.schema.SERVICE_TABLES`) with each
type in its SQLite family, a PointZ as three REAL columns, and the file's ``meta`` table.

:func:`converge` brings any file to exactly that: it creates a missing table, rebuilds one
whose columns differ (a new table, copy the common columns and fill the new ones, drop the
old, rename; the procedure of SQLite's "ALTER TABLE" page), and creates or drops indexes. So a
new table or column in ``schema.py`` (with its Alembic version for PostGIS) is all an old
file needs; a new NOT NULL column without a default needs a fill expression
(:data:`hdmap.store.sqlite_versions.FILLS`).
"""

from __future__ import annotations

import sqlite3
from collections.abc import Mapping
from functools import cache
from typing import Any

import sqlalchemy as sa
from geoalchemy2 import Geometry
from sqlalchemy.dialects import sqlite
from sqlalchemy.schema import CreateIndex, CreateTable

from hdmap.errors import InfraError
from hdmap.store.schema import SERVICE_TABLES, metadata

DIALECT = sqlite.dialect()


def point_columns(c: sa.Column[object]) -> tuple[str, str, str]:
    """The SQLite names of a PointZ column: ``info["sqlite"]``, else ``lat`` / ``lon`` /
    ``h`` after the prefix of ``geom`` (``survey_geom``: ``survey_lat``, ...)."""
    named = c.info.get("sqlite")
    if named is not None:
        lat, lon, h = named
        return str(lat), str(lon), str(h)
    prefix = c.name.removesuffix("geom")
    return f"{prefix}lat", f"{prefix}lon", f"{prefix}h"


def sqlite_type(t: sa.types.TypeEngine[Any]) -> sa.types.TypeEngine[Any]:
    """A column type's SQLite family: TEXT (strings and JSON: the store reads and writes the
    JSON text itself), INTEGER (integers and booleans), REAL, BLOB."""
    if isinstance(t, sa.Boolean | sa.Integer):  # BigInteger too: INTEGER PRIMARY KEY is the rowid
        return sa.INTEGER()
    if isinstance(t, sa.Float):
        return sa.REAL()
    if isinstance(t, sa.LargeBinary):
        return sa.BLOB()
    if isinstance(t, sa.String | sa.types.JSON):  # Text, JSON and JSONB
        return sa.TEXT()
    if isinstance(t, sa.DateTime):
        raise TypeError("a map table keeps times as Unix ns (BIGINT *_ns), not DateTime")
    raise TypeError(f"no SQLite family for the type {t!r}")


def _columns(c: sa.Column[object]) -> list[sa.Column[object]]:
    fks = [sa.ForeignKey(fk.target_fullname) for fk in c.foreign_keys]
    if isinstance(c.type, Geometry):
        return [sa.Column(name, sa.REAL(), nullable=c.nullable) for name in point_columns(c)]
    default = c.server_default
    arg = getattr(default, "arg", None)
    if isinstance(c.type, sa.Boolean) and arg is not None and not isinstance(arg, str):
        arg = "0" if str(arg.compile(dialect=DIALECT)).lower() in ("0", "false") else "1"
    return [sa.Column(c.name, sqlite_type(c.type), *fks, primary_key=c.primary_key,
                   nullable=c.nullable, server_default=arg, unique=bool(c.unique))]


@cache
def sqlite_metadata() -> sa.MetaData:
    """The SQLite map store's tables and indexes, derived from :mod:`hdmap.store.schema`."""
    md = sa.MetaData()
    sa.Table("meta", md, sa.Column("key", sa.TEXT(), primary_key=True),
             sa.Column("value", sa.TEXT(), nullable=False))
    for t in metadata.sorted_tables:
        if t.name in SERVICE_TABLES:
            continue
        auto = any(c.primary_key and c.autoincrement is True for c in t.columns)
        out = sa.Table(t.name, md, *(x for c in t.columns for x in _columns(c)),
                    sqlite_autoincrement=auto)
        for ix in t.indexes:
            names: list[str] = []
            for c in ix.columns:
                names += list(point_columns(c)[:2]) if isinstance(c.type, Geometry) else [c.name]
            sa.Index(ix.name, *(out.c[n] for n in names), unique=bool(ix.unique),
                     sqlite_where=ix.dialect_options["sqlite"]["where"])
    return md


def table_ddl(t: sa.Table, name: str | None = None) -> str:
    sql = str(CreateTable(t).compile(dialect=DIALECT)).strip()
    return sql if name is None else sql.replace(f"CREATE TABLE {t.name} (",
                                                f"CREATE TABLE {name} (", 1)


def ddl() -> list[str]:
    """Every statement that builds a new file (tables, then indexes)."""
    md = sqlite_metadata()
    return [*(table_ddl(t) for t in md.sorted_tables),
            *(str(CreateIndex(ix).compile(dialect=DIALECT)) for t in md.sorted_tables
              for ix in sorted(t.indexes, key=lambda i: str(i.name)))]


Shape = set[tuple[str, str, bool, bool]]  # (column, type, not null, primary key)


def file_columns(c: sqlite3.Connection, table: str) -> Shape:
    return {(str(r[1]), str(r[2]).upper(), bool(r[3]) or bool(r[5]), bool(r[5]))
            for r in c.execute(f"PRAGMA table_info({table})")}


def wanted_columns(t: sa.Table) -> Shape:
    return {(c.name, str(c.type.compile(dialect=DIALECT)).upper(),
             not c.nullable or c.primary_key, bool(c.primary_key)) for c in t.columns}


def converge(c: sqlite3.Connection, fills: Mapping[tuple[str, str], str]) -> list[str]:
    """Bring the file's tables and indexes to :func:`sqlite_metadata`, inside the caller's
    transaction (``fills``: an SQL expression over the old row for each new NOT NULL column
    without a default). Returns what it did, one line a table or index."""
    done: list[str] = []
    md = sqlite_metadata()
    have = {str(r[0]) for r in c.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    for t in md.sorted_tables:
        if t.name not in have:
            c.execute(table_ddl(t))
            done.append(f"created {t.name}")
        elif file_columns(c, t.name) != wanted_columns(t):
            _rebuild(c, t, fills)
            done.append(f"rebuilt {t.name}")
    wanted = {str(ix.name): ix for t in md.sorted_tables for ix in t.indexes}
    present = {str(r[0]): str(r[1]) for r in c.execute(
        "SELECT name, tbl_name FROM sqlite_master WHERE type = 'index' AND sql IS NOT NULL")}
    partial = {str(r[1]): bool(r[4]) for t in {*present.values()}
               for r in c.execute(f"PRAGMA index_list({t})")}
    for name, table in present.items():
        ix = wanted.get(name)
        if ix is None or ix.table is None or ix.table.name != table or [
                str(r[2]) for r in c.execute(f"PRAGMA index_info({name})")] != [
                col.name for col in ix.columns] or partial.get(name, False) != (
                ix.dialect_options["sqlite"]["where"] is not None):
            c.execute(f"DROP INDEX {name}")
            done.append(f"dropped index {name}")
            present[name] = ""
    for name, ix in wanted.items():
        if present.get(name, "") == "":
            c.execute(str(CreateIndex(ix).compile(dialect=DIALECT)))
            done.append(f"created index {name}")
    return done


def _rebuild(c: sqlite3.Connection, t: sa.Table,
             fills: Mapping[tuple[str, str], str]) -> None:
    old = {name for name, *_ in file_columns(c, t.name)}
    cols, exprs = [], []
    for col in t.columns:
        if col.name in old:
            cols.append(col.name)
            exprs.append(col.name)
        elif (t.name, col.name) in fills:
            cols.append(col.name)
            exprs.append(fills[(t.name, col.name)])
        elif not col.nullable and col.server_default is None and not col.primary_key:
            raise InfraError(f"the map database needs {t.name}.{col.name} (NOT NULL) but has "
                             "no fill for its old rows (hdmap.store.sqlite_versions.FILLS)")
    tmp = f"_new_{t.name}"
    c.execute(f"DROP TABLE IF EXISTS {tmp}")
    c.execute(table_ddl(t, tmp))
    c.execute(f"INSERT INTO {tmp} ({', '.join(cols)}) SELECT {', '.join(exprs)} FROM {t.name}")
    c.execute(f"DROP TABLE {t.name}")
    c.execute(f"ALTER TABLE {tmp} RENAME TO {t.name}")
