"""What the two SQL stores share: engines (PostgreSQL), the classification of database
errors into ours, the one retry loop of an apply, and :class:`SqlMapStore`, every read,
review and write of the :class:`hdmap.ports.MapStore` contract written once over two
primitives a backend gives (rows of a query, rows a statement changed) and its
:class:`~hdmap.store.history_sql.Dialect` (how it spells positions, JSON and no limit).

Both stores have the same columns (one schema, :mod:`hdmap.store.schema`) but for positions
(PostGIS: PointZ; SQLite: lat / lon / h), so their SQL differs only there."""

from __future__ import annotations

import json
import os
import time
import weakref
from collections.abc import Callable, Mapping, Sequence
from contextlib import AbstractContextManager
from typing import Any, TypeVar

from sqlalchemy import Engine, create_engine
from sqlalchemy.exc import DBAPIError

from hdmap.errors import InfraError, TransientError
from hdmap.mapping import history as h
from hdmap.mapping import review as rv
from hdmap.mapping.types import Candidate, MapDiff, MapObject, Params, SessionEvidence
from hdmap.ports import Region
from hdmap.store import history_sql as hs
from hdmap.store.apply import DryRun, apply_evidence
from hdmap.store.codec import encode_views, object_from
from hdmap.store.incremental import (
    IncrementalTx,
    RefitResult,
    mark_dirty,
    refit,
    refit_due,
    replay_from_scratch,
)

T = TypeVar("T")
Row = Any  # a sqlite3.Row or a SQLAlchemy RowMapping: r["column"], dict(r)
TRANSIENT_SQLSTATES = frozenset({"40001", "40P01", "55P03"})  # serialisation, deadlock, lock
AROUND = "min_lat <= :lat AND max_lat >= :lat AND min_lon <= :lon AND max_lon >= :lon"
TOUCHING = ("min_lat <= :max_lat AND max_lat >= :min_lat AND min_lon <= :max_lon AND "
            "max_lon >= :min_lon")
REVIEW_COLS = f"source, revision, attributes, {hs.OBJECT_REVIEW}"


def object_cols(json_agg: str, empty: str, bare: bool = False) -> str:
    """A map object's columns but its position (each store adds lat, lon, h its way), its
    session sets aggregated from its rows in ``object_sessions`` with the backend's
    ``json_agg`` (``bare``: ``empty``, the backend's empty JSON array)."""
    sets = ", ".join(
        f"{empty} AS {k}_by" if bare else
        f"COALESCE((SELECT {json_agg}(s.session_id) FROM object_sessions s WHERE "
        f"s.object_id = map_objects.object_id AND s.kind = '{k}'), {empty}) AS {k}_by"
        for k in ("seen", "missed"))
    return ("object_id, cls, status, first_seen_ns, last_seen_ns, support, misses, "
            f"{sets}, existence_llr")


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


def classify_sqlite_error(exc: Exception, path: str, timeout_s: float) -> InfraError:
    """A SQLite file still locked after ``timeout_s`` is a lost race; anything else of the
    file's is the database's."""
    if "locked" in str(exc) or "busy" in str(exc):
        return TransientError(f"the map database {path} stayed locked for {timeout_s:g} s: "
                              f"{exc}")
    return InfraError(f"map database {path}: {exc}", "infra.database")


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


def retry_transient(run: Callable[[], T], tries: int, what: str,
                    backoff_s: float = 0.05) -> T:
    """``run`` (one transaction) again after a lost race, with backoff (``backoff_s``,
    doubling), ``tries`` times in all; then :class:`TransientError` ``infra.contention``
    (the task's backoff takes over). The one retry loop of the stores and the service
    database (:func:`hdmap.service.db.transaction`)."""
    for attempt in range(tries):
        try:
            return run()
        except TransientError as exc:
            if attempt == tries - 1:
                raise TransientError(f"could not {what} after {tries} tries: {exc}",
                                     "infra.contention") from exc
            time.sleep(backoff_s * 2**attempt)
    raise AssertionError("unreachable")


def js(v: Any) -> Any:
    """A JSON column's value: SQLite gives its text, PostGIS (JSONB) the value."""
    return json.loads(v) if isinstance(v, str | bytes) else v


def row_object(r: Row) -> MapObject:
    d = dict(r)
    d["seen_by"], d["missed_by"] = js(d["seen_by"]), js(d["missed_by"])
    return object_from(d, (float(r["lat"]), float(r["lon"]), float(r["h"])))


def stored_object(r: Row) -> h.StoredObject:
    return h.StoredObject(row_object(r), "phone" if r["source"] == "phone" else "survey",
                          int(r["revision"]), rv.object_review(r["review_state"]),
                          dict(js(r["attributes"]) or {}), r["review_action"])


def region_params(r: Region) -> dict[str, float]:
    return {"min_lat": r.min_lat, "min_lon": r.min_lon, "max_lat": r.max_lat,
            "max_lon": r.max_lon}


def evidence_params(e: SessionEvidence, region: Region) -> dict[str, Any]:
    """Bind parameters of a ``session_evidence`` row (the views encoded, ids as JSON)."""
    return {"s": e.session_id, "t": e.t_ns, **region_params(region),
            "v": encode_views(e.views), "vis": json.dumps(sorted(e.visible_ids))}


class SqlMapStore:
    """The contract over a backend's :meth:`_conn` (a transaction), :meth:`_rows`,
    :meth:`_run` and :meth:`_tx` (its :class:`~hdmap.store.incremental.IncrementalTx`)."""

    dialect: hs.Dialect
    retries: int

    def _conn(self, write: bool = False) -> AbstractContextManager[Any]:
        raise NotImplementedError

    def _rows(self, c: Any, sql: str, p: Mapping[str, Any] | None = None) -> Sequence[Row]:
        raise NotImplementedError

    def _run(self, c: Any, sql: str, p: Mapping[str, Any]) -> int:
        raise NotImplementedError

    def _tx(self, c: Any) -> IncrementalTx:
        raise NotImplementedError

    def _lock_apply(self, tx: IncrementalTx, region: Region, params: Params) -> None:
        """Locks an apply takes before it reads (none: SQLite's write lock holds the file)."""

    def _one(self, c: Any, sql: str, p: Mapping[str, Any] | None = None) -> Row | None:
        rows = self._rows(c, sql, p)
        return rows[0] if rows else None

    def _page(self, limit: int | None, offset: int) -> dict[str, Any]:
        return {"lim": self.dialect.unlimited if limit is None else limit, "off": offset}

    # -- queries
    def objects_in(self, region: Region) -> list[MapObject]:
        with self._conn() as c:
            return self._tx(c).current_objects(region)

    def survey_objects_in(self, region: Region) -> list[MapObject]:
        with self._conn() as c:
            return self._tx(c).survey_objects(region)

    def candidates_in(self, region: Region) -> list[Candidate]:
        with self._conn() as c:
            return self._tx(c).region_candidates(region)

    def all_objects(self) -> list[MapObject]:
        with self._conn() as c:
            rows = self._rows(c, f"SELECT {self.dialect.object_cols} FROM map_objects "
                                 "ORDER BY object_id")
        return [row_object(r) for r in rows]

    def count(self) -> int:
        with self._conn() as c:
            r = self._one(c, "SELECT count(*) AS n FROM map_objects")
        return int(r["n"]) if r else 0

    # -- MapHistory
    def revisions(self) -> list[h.RevisionInfo]:
        with self._conn() as c:
            rows = self._rows(c, "SELECT * FROM map_revisions ORDER BY revision")
        return [hs.revision_from(r) for r in rows]

    def revision_at(self, t_ns: int) -> int:
        with self._conn() as c:
            r = self._one(c, "SELECT max(revision) AS v FROM map_revisions WHERE "
                             "applied_ns <= :t", {"t": t_ns})
        return int(r["v"] or 0) if r is not None else 0

    def changes(self, where: h.ChangeFilter, limit: int | None = None,
                offset: int = 0) -> tuple[list[h.Change], int]:
        sql, p = hs.change_where(where, self.dialect)
        with self._conn() as c:
            n = self._one(c, f"SELECT count(*) AS n FROM {hs.count_from(where)} WHERE {sql}", p)
            rows = self._rows(c, f"{self.dialect.change_sql} WHERE {sql} ORDER BY "
                                 f"{hs.change_order(where)} LIMIT :lim OFFSET :off",
                              {**p, **self._page(limit, offset)})
        return [hs.change_from(r) for r in rows], int(n["n"]) if n else 0

    def change(self, change_id: int) -> h.Change | None:
        with self._conn() as c:
            r = self._one(c, f"{self.dialect.change_sql} WHERE c.change_id = :i",
                          {"i": change_id})
        return None if r is None else hs.change_from(r)

    def object_history(self, object_id: str) -> list[h.Change]:
        return self.changes(h.ChangeFilter(actions=frozenset(h.ACTIONS),
                                           object_id=object_id))[0]

    def diff(self, rev_from: int, rev_to: int, box: h.Box | None = None) -> list[h.DiffEntry]:
        sql, p = hs.diff_where(rev_from, rev_to, box, self.dialect)
        with self._conn() as c:
            rows = self._rows(c, f"{self.dialect.change_sql} WHERE {sql}", p)
        return h.net_diff(rv.published_changes(hs.change_from(r) for r in rows), box)

    def objects(self, where: h.ObjectFilter, limit: int | None = None,
                offset: int = 0) -> tuple[list[h.StoredObject], int]:
        sql, p = hs.object_where(where, self.dialect)
        with self._conn() as c:
            n = self._one(c, f"SELECT count(*) AS n FROM map_objects WHERE {sql}", p)
            rows = self._rows(c, f"SELECT {self.dialect.object_cols}, {REVIEW_COLS} FROM "
                                 f"map_objects WHERE {sql} ORDER BY {hs.object_order(where)} "
                                 "LIMIT :lim OFFSET :off", {**p, **self._page(limit, offset)})
        return [stored_object(r) for r in rows], int(n["n"]) if n else 0

    def object(self, object_id: str) -> h.StoredObject | None:
        with self._conn() as c:
            r = self._one(c, f"SELECT {self.dialect.object_cols}, {REVIEW_COLS} FROM "
                             f"map_objects WHERE object_id = :i AND {hs.OBJECT_PUBLISHED}",
                          {"i": object_id})
        return None if r is None else stored_object(r)

    # -- MapReview
    def proposals(self, states: frozenset[str] | None = None, limit: int | None = None,
                  offset: int = 0) -> tuple[list[rv.Proposal], int]:
        sql, p = hs.proposal_states_where(states)
        with self._conn() as c:
            n = self._one(c, f"SELECT count(*) AS n FROM change_proposals WHERE {sql}", p)
            rows = self._rows(c, f"{hs.PROPOSAL_SQL} WHERE {sql} ORDER BY proposal_id LIMIT "
                                 ":lim OFFSET :off", {**p, **self._page(limit, offset)})
        return [hs.proposal_from(r) for r in rows], int(n["n"]) if n else 0

    def proposal(self, proposal_id: int) -> rv.Proposal | None:
        with self._conn() as c:
            r = self._one(c, f"{hs.PROPOSAL_SQL} WHERE proposal_id = :i", {"i": proposal_id})
        return None if r is None else hs.proposal_from(r)

    def decisions(self, proposal_id: int) -> list[rv.Decision]:
        with self._conn() as c:
            rows = self._rows(c, f"{hs.DECISION_SQL} WHERE proposal_id = :i ORDER BY "
                                 "decision_id", {"i": proposal_id})
        return [hs.decision_from(r) for r in rows]

    def decide(self, proposal_id: int, action: str, reviewer: str, comment: str,
               if_version: int) -> rv.Proposal:
        """Compare-and-set on the version: of two reviewers who saw the same version, the
        second's UPDATE waits for the first's write lock, then matches no row (stale)."""
        with self._conn(write=True) as c:
            r = self._one(c, f"{hs.PROPOSAL_SQL} WHERE proposal_id = :i", {"i": proposal_id})
            if r is None:
                raise rv.not_found(proposal_id)
            p = hs.proposal_from(r)
            to = rv.next_status(p, action, if_version)
            now = time.time_ns()
            o = self._one(c, f"SELECT {self.dialect.object_cols} FROM map_objects WHERE "
                             "object_id = :i", {"i": p.object_id})
            obj = None if o is None else row_object(o)
            rej = rv.rejection(p.kind, to, obj, () if obj is None else [
                s["session_id"] for s in self._rows(
                    c, f"SELECT session_id FROM session_evidence WHERE {AROUND}",
                    {"lat": obj.llh[0], "lon": obj.llh[1]})])
            n = self._run(c, "UPDATE change_proposals SET status = :to, version = version + 1, "
                             "comment = :c, decided_ns = :now, decided_by = :who, feedback = "
                             f"{self.dialect.json_param('fb')} WHERE proposal_id = :i AND "
                             "version = :v",
                          {"to": to, "c": comment, "now": now, "who": reviewer,
                           "i": proposal_id, "v": if_version,
                           "fb": None if rej is None else json.dumps(rv.rejection_json(rej))})
            if n != 1:
                raise rv.stale(p, if_version)
            status = rv.engine_status_after(p.kind, p.status, to)
            if status is not None:
                self._run(c, "UPDATE map_objects SET status = :s WHERE object_id = :i",
                          {"s": status, "i": p.object_id})
                if obj is not None and obj.status != status:  # promote re-judges around it
                    mark_dirty(self._tx(c), [(f"{obj.object_id} review", obj)])
            self._run(c, "INSERT INTO review_decisions (proposal_id, action, from_status, "
                         "to_status, comment, reviewer, decided_ns) VALUES (:i, :a, :f, :to, "
                         ":c, :who, :now)",
                      {"i": proposal_id, "a": action, "f": p.status, "to": to, "c": comment,
                       "who": reviewer, "now": now})
            r = self._one(c, f"{hs.PROPOSAL_SQL} WHERE proposal_id = :i", {"i": proposal_id})
        assert r is not None
        return hs.proposal_from(r)

    # -- writes
    def refit_due(self, params: Params) -> bool:
        """Whether ``params.refit_every`` fast applies ran since the last refit."""
        with self._conn() as c:
            return refit_due(self._tx(c), params)

    def refit(self, params: Params, tolerance: float) -> RefitResult:
        """Refit the detection model and replay with it if it moved (hdmap.store.incremental)."""
        with self._conn(write=True) as c:
            return refit(self._tx(c), params, tolerance)

    def replayed(self, params: Params) -> list[MapObject]:
        """The map a replay from scratch gives with the stored model (nothing written)."""
        with self._conn(write=True) as c:
            return replay_from_scratch(self._tx(c), params).objects

    def apply(self, evidence: SessionEvidence, region: Region, params: Params,
              dry_run: bool = False, retries: int | None = None) -> MapDiff:
        def once() -> MapDiff:
            try:
                with self._conn(write=True) as c:
                    tx = self._tx(c)
                    self._lock_apply(tx, region, params)
                    diff = apply_evidence(tx, evidence, region, params)
                    if dry_run:
                        raise DryRun(diff)  # rolls the transaction back
                    return diff
            except DryRun as done:
                return done.diff

        return retry_transient(once, retries or self.retries,
                               f"apply session {evidence.session_id}")
