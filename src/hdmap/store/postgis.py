"""The PostGIS map store: the repository contract of :class:`hdmap.ports.MapStore`
(:class:`hdmap.store.sql.SqlMapStore`) over PostgreSQL + PostGIS (schema in
``hdmap.store.schema``, migrations in ``hdmap/migrations/``).

Region queries use the GiST index (``geom && envelope``; radius queries add ``ST_DWithin`` on
geography). ``apply`` runs in one transaction that first takes PostgreSQL advisory locks on
the map tiles its area covers (sorted, so two workers cannot deadlock on the same tiles), so
concurrent workers on one area are serialised and lose no update; a session already applied
(unique ``session_evidence.session_id``) changes nothing.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any

from sqlalchemy import Connection, Engine, text
from sqlalchemy.exc import DBAPIError

from hdmap.mapping.history import Change, ChangeFilter, ObjectFilter, StoredObject
from hdmap.mapping.types import MapObject, Params
from hdmap.ports import Region
from hdmap.store import history_sql as hs
from hdmap.store.apply import closure
from hdmap.store.incremental import IncrementalTx
from hdmap.store.postgis_tx import COLS, ENV, PostgisTx
from hdmap.store.sql import (
    REVIEW_COLS,
    Row,
    SqlMapStore,
    classify_db_error,
    make_engine,
    region_params,
    row_object,
    stored_object,
)

__all__ = ["PostgisMapStore", "classify_db_error", "make_engine"]


DIALECT = hs.Dialect(
    change_box=f"c.geom && {ENV}", change_before_box=f"c.before_geom && {ENV}",
    change_h="ST_Z(c.geom)", object_box=f"geom && {ENV}", object_h="ST_Z(geom)",
    object_cols=COLS,
    change_sql=hs.change_sql(", ".join(
        f"ST_Y(c.{g}) AS {p}lat, ST_X(c.{g}) AS {p}lon, ST_Z(c.{g}) AS {p}h"
        for g, p in (("geom", ""), ("before_geom", "b_"), ("after_geom", "a_")))),
    json_param=lambda name: f"CAST(:{name} AS jsonb)", unlimited=None)


class PostgisMapStore(SqlMapStore):
    dialect = DIALECT

    def __init__(self, url_or_engine: str | Engine, retries: int = 5) -> None:
        self.engine = make_engine(url_or_engine) if isinstance(url_or_engine, str) \
            else url_or_engine
        self.retries = retries

    @contextmanager
    def _conn(self, write: bool = False) -> Iterator[Connection]:
        try:
            with self.engine.begin() as conn:
                yield conn
        except DBAPIError as exc:
            typed = classify_db_error(exc)
            if typed is exc:
                raise
            raise typed from exc

    def _rows(self, c: Connection, sql: str,
              p: Mapping[str, Any] | None = None) -> Sequence[Row]:
        return c.execute(text(sql), dict(p or {})).mappings().all()

    def _run(self, c: Connection, sql: str, p: Mapping[str, Any]) -> int:
        return int(c.execute(text(sql), dict(p)).rowcount)

    def _tx(self, c: Connection) -> PostgisTx:
        return PostgisTx(c)

    def _lock_apply(self, tx: IncrementalTx, region: Region, params: Params) -> None:
        tx.lock(region)
        if params.apply_mode != "incremental":  # that one locks what it replays
            area, _ = closure(tx, region)
            tx.lock(area)  # more tiles when earlier sessions reach further

    # -- queries PostGIS answers with its spatial index
    def objects_near(self, lat: float, lon: float, radius_m: float) -> list[MapObject]:
        """Objects within ``radius_m`` (geodesic) of a point, using the spatial index."""
        with self._conn() as c:
            rows = self._rows(c, f"SELECT {COLS} FROM map_objects WHERE geom && {ENV} AND "
                                 "ST_DWithin(geom::geography, ST_SetSRID(ST_MakePoint(:lon, "
                                 ":lat), 4326)::geography, :r)",
                              {**region_params(Region.around(lat, lon, radius_m)), "lat": lat,
                               "lon": lon, "r": radius_m})
        return [row_object(r) for r in rows]

    def objects_in_polygon(self, wkt: str) -> list[MapObject]:
        """Objects inside a polygon given as WKT in lon/lat (EPSG:4326)."""
        with self._conn() as c:
            rows = self._rows(c, f"SELECT {COLS} FROM map_objects WHERE ST_Intersects("
                                 "geom, ST_GeomFromText(:wkt, 4326))", {"wkt": wkt})
        return [row_object(r) for r in rows]

    # -- pages of a box: one query, the page and (a window) the count
    def _window(self, sql: str, p: dict[str, Any], limit: int | None,
                offset: int) -> tuple[Sequence[Row], int]:
        with self._conn() as c:
            rows = self._rows(c, sql, {**p, **self._page(limit, offset)})
        return rows, int(rows[0]["n_matched"]) if rows else 0

    def changes(self, where: ChangeFilter, limit: int | None = None,
                offset: int = 0) -> tuple[list[Change], int]:
        if where.box is None:
            return super().changes(where, limit, offset)
        sql, p = hs.change_where(where, DIALECT)
        rows, n = self._window(
            f"SELECT k.n_matched, {DIALECT.change_sql.removeprefix('SELECT ')} JOIN (SELECT "
            f"c.change_id, count(*) OVER () AS n_matched FROM {hs.count_from(where)} WHERE "
            f"{sql} ORDER BY {hs.change_order(where)} LIMIT :lim OFFSET :off) k ON "
            "k.change_id = c.change_id ORDER BY c.change_id", p, limit, offset)
        return ([hs.change_from(r) for r in rows], n) if rows else super().changes(
            where, limit, offset)

    def objects(self, where: ObjectFilter, limit: int | None = None,
                offset: int = 0) -> tuple[list[StoredObject], int]:
        if where.box is None:
            return super().objects(where, limit, offset)
        sql, p = hs.object_where(where, DIALECT)
        rows, n = self._window(
            f"SELECT k.n_matched, {COLS}, {REVIEW_COLS} FROM map_objects JOIN (SELECT "
            f"object_id, count(*) OVER () AS n_matched FROM map_objects WHERE {sql} ORDER BY "
            f"{hs.object_order(where)} LIMIT :lim OFFSET :off) k USING (object_id) ORDER BY "
            "object_id", p, limit, offset)
        return ([stored_object(r) for r in rows], n) if rows else super().objects(
            where, limit, offset)

    # -- writes
    def import_objects(self, objects: Iterable[MapObject],
                       attributes: Iterable[dict[str, Any]] | None = None,
                       batch: int = 50_000) -> int:
        """Insert surveyed objects with COPY (fast); existing ids are an error."""
        attrs = iter(attributes) if attributes is not None else None
        n = 0
        with self._conn() as c:
            raw = c.connection.driver_connection
            assert raw is not None
            with raw.cursor() as cur, cur.copy(
                    "COPY map_objects (object_id, cls, geom, survey_geom, source, attributes, "
                    "status, support, misses, revision) FROM STDIN") as cp:
                for o in objects:
                    a = next(attrs) if attrs is not None else {}
                    g = f"SRID=4326;POINT Z ({o.llh[1]!r} {o.llh[0]!r} {o.llh[2]!r})"
                    cp.write_row((o.object_id, o.cls, g, g, "survey", json.dumps(a), "active",
                                  0, 0, 0))
                    n += 1
        return n
