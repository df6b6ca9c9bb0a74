"""The embedded map store for the demo and laptops: SQLite from the standard library, the
same repository contract as PostGIS (:class:`hdmap.store.sql.SqlMapStore`; tests run the same
contract against both), its DDL generated from :mod:`hdmap.store.schema`
(:mod:`hdmap.store.sqlite_schema`; older files upgrade on open, :mod:`hdmap.store.sqlite_versions`).

Region queries filter on indexed latitude/longitude columns (a bounding box). ``apply``
holds SQLite's write lock for the whole read-derive-write (``BEGIN IMMEDIATE``), so parallel
processes on one file are serialised; a session already applied changes nothing.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from hdmap.errors import InfraError
from hdmap.mapping.types import MapObject
from hdmap.store.history_sql import Dialect, change_sql
from hdmap.store.sql import Row, SqlMapStore, classify_sqlite_error
from hdmap.store.sqlite_tx import COLS, SqliteTx
from hdmap.store.sqlite_versions import DDL, MIGRATIONS, SCHEMA_VERSION, upgrade

__all__ = ["DDL", "MIGRATIONS", "SCHEMA_VERSION", "SqliteMapStore"]  # the versions for tests
_BOX = "BETWEEN :min_lat AND :max_lat AND {p}lon BETWEEN :min_lon AND :max_lon"
DIALECT = Dialect(
    change_box="c.lat " + _BOX.format(p="c."), change_before_box="c.b_lat " + _BOX.format(p="c.b_"),
    change_h="c.h", object_box="lat " + _BOX.format(p=""), object_h="h", object_cols=COLS,
    change_sql=change_sql("c.lat, c.lon, c.h, c.b_lat, c.b_lon, c.b_h, c.a_lat, c.a_lon, "
                          "c.a_h"),
    json_param=lambda name: f":{name}", unlimited=-1)


class SqliteMapStore(SqlMapStore):
    dialect = DIALECT

    def __init__(self, path: str | Path, timeout_s: float = 60.0, retries: int = 3) -> None:
        self.path = str(path).removeprefix("sqlite:///")
        self.timeout_s, self.retries = timeout_s, retries
        c = sqlite3.connect(self.path, timeout=self.timeout_s, isolation_level=None)
        try:
            c.execute("BEGIN IMMEDIATE")
            upgrade(c)
            c.execute("COMMIT")
        except sqlite3.Error as exc:
            if c.in_transaction:
                c.execute("ROLLBACK")
            raise InfraError(f"cannot open the map database {self.path}: {exc}") from exc
        finally:
            c.close()

    @contextmanager
    def _conn(self, write: bool = False) -> Iterator[sqlite3.Connection]:
        try:
            c = sqlite3.connect(self.path, timeout=self.timeout_s, isolation_level=None)
        except sqlite3.OperationalError as exc:
            raise InfraError(f"cannot open the map database {self.path}: {exc}") from exc
        c.row_factory = sqlite3.Row
        try:
            c.execute("BEGIN IMMEDIATE" if write else "BEGIN")
            yield c
            c.execute("COMMIT")
        except sqlite3.OperationalError as exc:
            if c.in_transaction:
                c.execute("ROLLBACK")
            raise classify_sqlite_error(exc, self.path, self.timeout_s) from exc
        except BaseException:
            if c.in_transaction:
                c.execute("ROLLBACK")
            raise
        finally:
            c.close()

    def _rows(self, c: sqlite3.Connection, sql: str,
              p: Mapping[str, Any] | None = None) -> Sequence[Row]:
        return c.execute(sql, p or {}).fetchall()

    def _run(self, c: sqlite3.Connection, sql: str, p: Mapping[str, Any]) -> int:
        return int(c.execute(sql, p).rowcount)

    def _tx(self, c: sqlite3.Connection) -> SqliteTx:
        return SqliteTx(c)

    def schema_version(self) -> int:
        with self._conn() as c:
            return int(c.execute("SELECT value FROM meta WHERE key = 'schema_version'")
                       .fetchone()[0])

    def import_objects(self, objects: Iterable[MapObject],
                       attributes: Iterable[dict[str, Any]] | None = None) -> int:
        attrs = iter(attributes) if attributes is not None else None
        rows = ((o.object_id, o.cls, *o.llh, *o.llh,
                 json.dumps(next(attrs) if attrs is not None else {})) for o in objects)
        with self._conn(write=True) as c:
            cur = c.executemany(
                "INSERT INTO map_objects (object_id, cls, lat, lon, h, source, survey_lat, "
                "survey_lon, survey_h, attributes, status, support, misses, revision) VALUES "
                "(?, ?, ?, ?, ?, 'survey', ?, ?, ?, ?, 'active', 0, 0, 0)", rows)
            return int(cur.rowcount)
