"""The PostGIS map store: the repository contract of :class:`hdmap.ports.MapStore` over
PostgreSQL + PostGIS (schema in ``hdmap.store.schema``, migrations in ``hdmap/migrations/``).

Region queries use the GiST index (``geom && envelope``; radius queries add ``ST_DWithin`` on
geography). ``apply`` runs in one transaction that first takes PostgreSQL advisory locks on
the map tiles its area covers (sorted, so two workers cannot deadlock on the same tiles), so
concurrent workers on one area are serialised and lose no update; a session already applied
(unique ``session_evidence.session_id``) changes nothing.
"""

from __future__ import annotations

import json
import os
import time
import weakref
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import Connection, Engine, create_engine, text
from sqlalchemy.exc import DBAPIError

from hdmap.errors import InfraError, TransientError
from hdmap.mapping.history import (
    ACTIONS,
    Box,
    Change,
    ChangeFilter,
    DiffEntry,
    ObjectFilter,
    RevisionInfo,
    StoredObject,
    net_diff,
)
from hdmap.mapping.review import (
    Decision,
    Proposal,
    engine_status_after,
    next_status,
    not_found,
    published_changes,
    rejection,
    rejection_json,
    stale,
)
from hdmap.mapping.types import Candidate, MapDiff, MapObject, Params, SessionEvidence
from hdmap.ports import Region
from hdmap.store.apply import DryRun, apply_evidence, closure
from hdmap.store.codec import candidate_from
from hdmap.store.history_sql import (
    CHANGE_FROM,
    OBJECT_PUBLISHED,
    OBJECT_REVIEW,
    Dialect,
    change_from,
    change_order,
    change_where,
    count_from,
    decision_from,
    diff_where,
    object_order,
    object_where,
    proposal_from,
    proposal_states_where,
    revision_from,
)
from hdmap.store.incremental import RefitResult, refit, refit_due, replay_from_scratch
from hdmap.store.postgis_tx import (
    COLS,
    ENV,
    PostgisTx,
    region_params,
    row_object,
    stored_object,
    utc,
)

TRANSIENT_SQLSTATES = frozenset({"40001", "40P01", "55P03"})  # serialisation, deadlock, lock


def classify_db_error(exc: DBAPIError) -> Exception:
    """Ours, typed: a lost race (:class:`TransientError`: run the transaction again), the
    database gone or refusing (:class:`InfraError`: retried with backoff), or the original
    error for anything else (a bug of ours: it must surface, not be retried)."""
    state = str(getattr(exc.orig, "sqlstate", "") or "")
    if state in TRANSIENT_SQLSTATES:
        return TransientError(f"transaction conflict ({state}): {exc.orig}")
    if exc.connection_invalidated or state.startswith(("08", "57P", "53")) or (
            not state and exc.__class__.__name__ == "OperationalError"):
        return InfraError(f"database unavailable: {exc.orig}", "infra.database")
    return exc


def make_engine(url: str) -> Engine:
    """An engine for ``postgresql://...`` (psycopg 3 driver)."""
    if url.startswith("postgresql://"):
        url = "postgresql+psycopg://" + url[len("postgresql://"):]
    return detach_after_fork(create_engine(url, pool_pre_ping=True, future=True))


def detach_after_fork(engine: Engine) -> Engine:
    """A process forked from this one (Celery's prefork pool recycles its children from a
    parent that already talks to the database) must not use the parent's pooled
    connections: two processes on one connection corrupt it (seen as "prepared statement
    already exists"). The child gets an empty pool; the parent's connections stay open for
    the parent."""
    ref = weakref.ref(engine)

    def after_in_child() -> None:
        e = ref()
        if e is not None:
            e.dispose(close=False)

    os.register_at_fork(after_in_child=after_in_child)
    return engine


class PostgisMapStore:
    def __init__(self, url_or_engine: str | Engine, retries: int = 5) -> None:
        self.engine = make_engine(url_or_engine) if isinstance(url_or_engine, str) \
            else url_or_engine
        self.retries = retries

    @contextmanager
    def _conn(self) -> Iterator[Connection]:
        try:
            with self.engine.begin() as conn:
                yield conn
        except DBAPIError as exc:
            typed = classify_db_error(exc)
            if typed is exc:
                raise
            raise typed from exc

    # -- queries
    def objects_in(self, region: Region) -> list[MapObject]:
        with self._conn() as c:
            return PostgisTx(c).current_objects(region)

    def objects_near(self, lat: float, lon: float, radius_m: float) -> list[MapObject]:
        """Objects within ``radius_m`` (geodesic) of a point, using the spatial index."""
        with self._conn() as c:
            rows = c.execute(text(
                f"SELECT {COLS} FROM map_objects WHERE geom && {ENV} AND ST_DWithin("
                "geom::geography, ST_SetSRID(ST_MakePoint(:lon, :lat), 4326)::geography, :r)"),
                {**region_params(Region.around(lat, lon, radius_m)), "lat": lat, "lon": lon,
                 "r": radius_m}).mappings().all()
        return [row_object(r) for r in rows]

    def objects_in_polygon(self, wkt: str) -> list[MapObject]:
        """Objects inside a polygon given as WKT in lon/lat (EPSG:4326)."""
        with self._conn() as c:
            rows = c.execute(text(f"SELECT {COLS} FROM map_objects WHERE ST_Intersects("
                                  "geom, ST_GeomFromText(:wkt, 4326))"), {"wkt": wkt})
            return [row_object(r) for r in rows.mappings().all()]

    def survey_objects_in(self, region: Region) -> list[MapObject]:
        with self._conn() as c:
            return PostgisTx(c).survey_objects(region)

    def candidates_in(self, region: Region) -> list[Candidate]:
        with self._conn() as c:
            rows = c.execute(text(f"SELECT payload FROM candidates WHERE geom && {ENV} "
                                  "ORDER BY obs_id"), region_params(region)).scalars().all()
        return [candidate_from(p) for p in rows]

    def all_objects(self) -> list[MapObject]:
        with self._conn() as c:
            rows = c.execute(text(f"SELECT {COLS} FROM map_objects ORDER BY object_id"))
            return [row_object(r) for r in rows.mappings().all()]

    def count(self) -> int:
        with self._conn() as c:
            return int(c.execute(text("SELECT count(*) FROM map_objects")).scalar_one())

    # -- MapHistory
    def revisions(self) -> list[RevisionInfo]:
        with self._conn() as c:
            rows = c.execute(text(
                f"SELECT r.*, {_APPLIED_NS} FROM map_revisions r ORDER BY revision")).mappings()
            return [revision_from(r) for r in rows.all()]

    def revision_at(self, t_ns: int) -> int:
        with self._conn() as c:
            v = c.execute(text("SELECT max(revision) FROM map_revisions WHERE applied_at <= :t"),
                          {"t": utc(t_ns)}).scalar()
        return int(v or 0)

    def changes(self, where: ChangeFilter, limit: int | None = None,
                offset: int = 0) -> tuple[list[Change], int]:
        sql, p = change_where(where, DIALECT)
        page = {**p, "lim": limit, "off": offset}
        with self._conn() as c:
            if where.box is not None:  # one query: the page and (a window) the count
                rows = c.execute(text(
                    f"SELECT k.n_matched, {_CHANGE_SQL.removeprefix('SELECT ')} JOIN (SELECT "
                    f"c.change_id, count(*) OVER () AS n_matched FROM {count_from(where)} "
                    f"WHERE {sql} ORDER BY {change_order(where)} LIMIT :lim OFFSET :off) k ON "
                    "k.change_id = c.change_id ORDER BY c.change_id"), page).mappings().all()
                if rows:
                    return [change_from(r) for r in rows], int(rows[0]["n_matched"])
            n = int(c.execute(text(f"SELECT count(*) FROM {count_from(where)} WHERE {sql}"),
                              p).scalar_one())
            rows = c.execute(text(f"{_CHANGE_SQL} WHERE {sql} ORDER BY {change_order(where)} "
                                  "LIMIT :lim OFFSET :off"), page).mappings().all()
            return [change_from(r) for r in rows], n

    def change(self, change_id: int) -> Change | None:
        with self._conn() as c:
            r = c.execute(text(f"{_CHANGE_SQL} WHERE c.change_id = :i"),
                          {"i": change_id}).mappings().first()
        return None if r is None else change_from(r)

    def object_history(self, object_id: str) -> list[Change]:
        return self.changes(ChangeFilter(actions=frozenset(ACTIONS), object_id=object_id))[0]

    def diff(self, rev_from: int, rev_to: int, box: Box | None = None) -> list[DiffEntry]:
        sql, p = diff_where(rev_from, rev_to, box, DIALECT)
        with self._conn() as c:
            rows = c.execute(text(f"{_CHANGE_SQL} WHERE {sql}"), p).mappings().all()
        return net_diff(published_changes(change_from(r) for r in rows), box)

    def objects(self, where: ObjectFilter, limit: int | None = None,
                offset: int = 0) -> tuple[list[StoredObject], int]:
        sql, p = object_where(where, DIALECT)
        page = {**p, "lim": limit, "off": offset}
        cols = f"{COLS}, source, revision, attributes, {OBJECT_REVIEW}"
        with self._conn() as c:
            if where.box is not None:  # one query: the page and (a window) the count
                rows = c.execute(text(
                    f"SELECT k.n_matched, {cols} FROM map_objects JOIN (SELECT object_id, "
                    f"count(*) OVER () AS n_matched FROM map_objects WHERE {sql} ORDER BY "
                    f"{object_order(where)} LIMIT :lim OFFSET :off) k USING (object_id) "
                    "ORDER BY object_id"), page).mappings().all()
                if rows:
                    return [stored_object(r) for r in rows], int(rows[0]["n_matched"])
            n = int(c.execute(text(f"SELECT count(*) FROM map_objects WHERE {sql}"),
                              p).scalar_one())
            rows = c.execute(text(f"SELECT {cols} FROM map_objects WHERE {sql} ORDER BY "
                                  f"{object_order(where)} LIMIT :lim OFFSET :off"),
                             page).mappings().all()
            return [stored_object(r) for r in rows], n

    def object(self, object_id: str) -> StoredObject | None:
        with self._conn() as c:
            r = c.execute(text(f"SELECT {COLS}, source, revision, attributes, {OBJECT_REVIEW} "
                               f"FROM map_objects WHERE object_id = :i AND {OBJECT_PUBLISHED}"),
                          {"i": object_id}).mappings().first()
        return None if r is None else stored_object(r)

    # -- MapReview
    def proposals(self, states: frozenset[str] | None = None, limit: int | None = None,
                  offset: int = 0) -> tuple[list[Proposal], int]:
        sql, p = proposal_states_where(states)
        with self._conn() as c:
            n = int(c.execute(text(f"SELECT count(*) FROM change_proposals WHERE {sql}"),
                              p).scalar_one())
            rows = c.execute(text(f"{_PROPOSAL_SQL} WHERE {sql} ORDER BY proposal_id LIMIT "
                                  ":lim OFFSET :off"), {**p, "lim": limit, "off": offset})
            return [proposal_from(r) for r in rows.mappings().all()], n

    def proposal(self, proposal_id: int) -> Proposal | None:
        with self._conn() as c:
            r = c.execute(text(f"{_PROPOSAL_SQL} WHERE proposal_id = :i"),
                          {"i": proposal_id}).mappings().first()
        return None if r is None else proposal_from(r)

    def decisions(self, proposal_id: int) -> list[Decision]:
        with self._conn() as c:
            rows = c.execute(text(f"{_DECISION_SQL} WHERE proposal_id = :i ORDER BY "
                                  "decision_id"), {"i": proposal_id}).mappings().all()
        return [decision_from(r) for r in rows]

    def decide(self, proposal_id: int, action: str, reviewer: str, comment: str,
               if_version: int) -> Proposal:
        """Compare-and-set on the version: of two reviewers who saw the same version, the
        second's UPDATE waits for the first's row lock, then matches no row (stale)."""
        with self._conn() as c:
            r = c.execute(text(f"{_PROPOSAL_SQL} WHERE proposal_id = :i"),
                          {"i": proposal_id}).mappings().first()
            if r is None:
                raise not_found(proposal_id)
            p = proposal_from(r)
            to = next_status(p, action, if_version)
            now = datetime.now(UTC)
            o = c.execute(text(f"SELECT {COLS} FROM map_objects WHERE object_id = :i"),
                          {"i": p.object_id}).mappings().first()
            obj = None if o is None else row_object(o)
            rej = rejection(p.kind, to, obj, () if obj is None else c.execute(text(
                "SELECT session_id FROM session_evidence WHERE min_lat <= :lat AND max_lat >= "
                ":lat AND min_lon <= :lon AND max_lon >= :lon"),
                {"lat": obj.llh[0], "lon": obj.llh[1]}).scalars().all())
            n = c.execute(text(
                "UPDATE change_proposals SET status = :to, version = version + 1, comment = :c, "
                "decided_at = :now, decided_by = :who, feedback = CAST(:fb AS jsonb) WHERE "
                "proposal_id = :i AND version = :v"),
                {"to": to, "c": comment, "now": now, "who": reviewer, "i": proposal_id,
                 "v": if_version,
                 "fb": None if rej is None else json.dumps(rejection_json(rej))}).rowcount
            if n != 1:
                raise stale(p, if_version)
            status = engine_status_after(p.kind, p.status, to)
            if status is not None:
                c.execute(text("UPDATE map_objects SET status = :s WHERE object_id = :i"),
                          {"s": status, "i": p.object_id})
            c.execute(text(
                "INSERT INTO review_decisions (proposal_id, action, from_status, to_status, "
                "comment, reviewer, decided_at) VALUES (:i, :a, :f, :to, :c, :who, :now)"),
                {"i": proposal_id, "a": action, "f": p.status, "to": to, "c": comment,
                 "who": reviewer, "now": now})
            r = c.execute(text(f"{_PROPOSAL_SQL} WHERE proposal_id = :i"),
                          {"i": proposal_id}).mappings().first()
        return proposal_from(r)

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

    def refit_due(self, params: Params) -> bool:
        """Whether ``params.refit_every`` fast applies ran since the last refit."""
        with self._conn() as c:
            return refit_due(PostgisTx(c), params)

    def refit(self, params: Params, tolerance: float) -> RefitResult:
        """Refit the detection model and replay with it if it moved (hdmap.store.incremental)."""
        with self._conn() as c:
            return refit(PostgisTx(c), params, tolerance)

    def replayed(self, params: Params) -> list[MapObject]:
        """The map a replay from scratch gives with the stored model (nothing written)."""
        with self._conn() as c:
            return replay_from_scratch(PostgisTx(c), params).objects

    def apply(self, evidence: SessionEvidence, region: Region, params: Params,
              dry_run: bool = False) -> MapDiff:
        for attempt in range(self.retries):
            try:
                with self._conn() as c:
                    tx = PostgisTx(c)
                    tx.lock(region)
                    if params.apply_mode != "incremental":  # that one locks what it replays
                        area, _ = closure(tx, region)
                        tx.lock(area)  # more tiles when earlier sessions reach further
                    diff = apply_evidence(tx, evidence, region, params)
                    if dry_run:
                        raise DryRun(diff)  # rolls the transaction back
                    return diff
            except DryRun as done:
                return done.diff
            except TransientError as exc:  # deadlock or serialisation failure: try again
                if attempt == self.retries - 1:
                    raise InfraError(f"could not apply session {evidence.session_id} after "
                                     f"{self.retries} tries: {exc}", "infra.contention") from exc
                time.sleep(0.05 * 2**attempt)
        raise AssertionError("unreachable")


DIALECT = Dialect(
    change_box=f"c.geom && {ENV}", change_before_box=f"c.before_geom && {ENV}",
    change_h="ST_Z(c.geom)", object_box=f"geom && {ENV}", object_h="ST_Z(geom)",
    applied="r.applied_at", time_param=utc)
_APPLIED_NS = "(EXTRACT(EPOCH FROM r.applied_at) * 1000000)::bigint * 1000 AS applied_ns"
_CHANGE_SQL = (
    f"SELECT c.change_id, c.revision, r.session_id, {_APPLIED_NS}, c.object_id, c.cls, c.kind, "
    "ST_Y(c.geom) AS lat, ST_X(c.geom) AS lon, ST_Z(c.geom) AS h, "
    "ST_Y(c.before_geom) AS b_lat, ST_X(c.before_geom) AS b_lon, ST_Z(c.before_geom) AS b_h, "
    "ST_Y(c.after_geom) AS a_lat, ST_X(c.after_geom) AS a_lon, ST_Z(c.after_geom) AS a_h, "
    f"c.evidence, p.status AS review_state, p.proposal_id FROM {CHANGE_FROM}")


def _ns(col: str) -> str:
    return f"(EXTRACT(EPOCH FROM {col}) * 1000000)::bigint * 1000"


_PROPOSAL_SQL = ("SELECT proposal_id, change_id, revision, kind, object_id, status, version, "
                 f"comment, {_ns('created_at')} AS created_ns, {_ns('decided_at')} AS decided_ns, "
                 "decided_by FROM change_proposals")
_DECISION_SQL = ("SELECT decision_id, proposal_id, action, from_status, to_status, comment, "
                 f"reviewer, {_ns('decided_at')} AS decided_ns FROM review_decisions")
