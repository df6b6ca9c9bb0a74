"""The embedded map store for the demo and laptops: SQLite from the standard library, the
same repository contract as PostGIS (tests run the same contract against both).

Region queries filter on indexed latitude/longitude columns (a bounding box). ``apply``
holds SQLite's write lock for the whole read-derive-write (``BEGIN IMMEDIATE``), so parallel
processes on one file are serialised; a session already applied changes nothing.
"""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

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
from hdmap.store.apply import DryRun, apply_evidence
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
from hdmap.store.sqlite_tx import (
    AROUND,
    COLS,
    IN_REGION,
    SqliteTx,
    at_point,
    region_params,
    row_object,
    stored_object,
)

SCHEMA_VERSION = 6
DDL = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS map_objects (
  object_id TEXT PRIMARY KEY, cls TEXT NOT NULL, lat REAL NOT NULL, lon REAL NOT NULL,
  h REAL NOT NULL, source TEXT NOT NULL, survey_lat REAL, survey_lon REAL, survey_h REAL,
  attributes TEXT NOT NULL DEFAULT '{}', status TEXT NOT NULL, first_seen_ns INTEGER,
  last_seen_ns INTEGER, support INTEGER NOT NULL, misses INTEGER NOT NULL,
  revision INTEGER NOT NULL DEFAULT 0, seen_by TEXT NOT NULL, missed_by TEXT NOT NULL);
CREATE INDEX IF NOT EXISTS ix_map_objects_lat_lon ON map_objects (lat, lon);
CREATE INDEX IF NOT EXISTS ix_map_objects_survey ON map_objects (survey_lat, survey_lon);
CREATE TABLE IF NOT EXISTS candidates (
  obs_id TEXT PRIMARY KEY, session_id TEXT NOT NULL, cls TEXT NOT NULL, lat REAL NOT NULL,
  lon REAL NOT NULL, payload TEXT NOT NULL);
CREATE INDEX IF NOT EXISTS ix_candidates_lat_lon ON candidates (lat, lon);
CREATE TABLE IF NOT EXISTS session_evidence (
  session_id TEXT PRIMARY KEY, t_ns INTEGER NOT NULL, min_lat REAL NOT NULL,
  min_lon REAL NOT NULL, max_lat REAL NOT NULL, max_lon REAL NOT NULL, views BLOB,
  visible_ids TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS observations (
  obs_id TEXT PRIMARY KEY, session_id TEXT NOT NULL REFERENCES session_evidence(session_id),
  payload TEXT NOT NULL);
CREATE INDEX IF NOT EXISTS ix_observations_session ON observations (session_id);
CREATE TABLE IF NOT EXISTS map_revisions (
  revision INTEGER PRIMARY KEY AUTOINCREMENT, session_id TEXT NOT NULL UNIQUE,
  t_ns INTEGER NOT NULL, applied_at TEXT NOT NULL DEFAULT CURRENT_TIMESTAMP,
  n_adds INTEGER NOT NULL, n_deletes INTEGER NOT NULL, n_keeps INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS map_changes (
  change_id INTEGER PRIMARY KEY AUTOINCREMENT, revision INTEGER NOT NULL
  REFERENCES map_revisions(revision), object_id TEXT NOT NULL, kind TEXT NOT NULL);
"""
# each step takes the file from version N - 1 to N (a new file starts at 1 and takes them all)
MIGRATIONS: dict[int, tuple[str, ...]] = {2: (  # history: positions, evidence, applied time
    "ALTER TABLE map_revisions ADD COLUMN applied_ns INTEGER NOT NULL DEFAULT 0",
    "ALTER TABLE map_revisions ADD COLUMN n_moves INTEGER NOT NULL DEFAULT 0",
    "UPDATE map_revisions SET applied_ns = CAST(strftime('%s', applied_at) AS INTEGER) "
    "* 1000000000",
    *(f"ALTER TABLE map_changes ADD COLUMN {c}" for c in (
        "cls TEXT", "lat REAL", "lon REAL", "h REAL", "b_lat REAL", "b_lon REAL", "b_h REAL",
        "a_lat REAL", "a_lon REAL", "a_h REAL", "evidence TEXT NOT NULL DEFAULT '{}'")),
    "UPDATE map_changes SET (cls, lat, lon, h) = (SELECT o.cls, o.lat, o.lon, o.h FROM "
    "map_objects o WHERE o.object_id = map_changes.object_id)",
    "CREATE INDEX ix_map_changes_lat_lon ON map_changes (lat, lon)",
    "CREATE INDEX ix_map_changes_revision ON map_changes (revision)",
    "CREATE INDEX ix_map_changes_object_id ON map_changes (object_id)",
    "CREATE INDEX ix_map_revisions_applied_ns ON map_revisions (applied_ns)",
), 3: (  # review: proposals tied to changes, and every decision
    "CREATE TABLE change_proposals (proposal_id INTEGER PRIMARY KEY AUTOINCREMENT, "
    "change_id INTEGER NOT NULL UNIQUE REFERENCES map_changes(change_id), revision INTEGER "
    "NOT NULL, kind TEXT NOT NULL, object_id TEXT NOT NULL, status TEXT NOT NULL, version "
    "INTEGER NOT NULL DEFAULT 1, comment TEXT, created_ns INTEGER NOT NULL, decided_ns INTEGER)",
    "CREATE INDEX ix_change_proposals_status ON change_proposals (status)",
    "CREATE INDEX ix_change_proposals_object_id ON change_proposals (object_id)",
    "CREATE TABLE review_decisions (decision_id INTEGER PRIMARY KEY AUTOINCREMENT, "
    "proposal_id INTEGER NOT NULL REFERENCES change_proposals(proposal_id), action TEXT NOT "
    "NULL, from_status TEXT, to_status TEXT NOT NULL, comment TEXT NOT NULL, reviewer TEXT "
    "NOT NULL, decided_ns INTEGER NOT NULL)",
    "CREATE INDEX ix_review_decisions_proposal_id ON review_decisions (proposal_id)",
), 4: (  # review feedback: the last reviewer, and what a rejection tells the engine
    "ALTER TABLE change_proposals ADD COLUMN decided_by TEXT",
    "ALTER TABLE change_proposals ADD COLUMN feedback TEXT",
    "UPDATE change_proposals SET decided_by = (SELECT d.reviewer FROM review_decisions d "
    "WHERE d.proposal_id = change_proposals.proposal_id ORDER BY d.decision_id DESC LIMIT 1)",
), 5: (  # the incremental apply: the existence estimate and the engine state kept
    "ALTER TABLE map_objects ADD COLUMN existence_llr REAL NOT NULL DEFAULT 0",
    "ALTER TABLE session_evidence ADD COLUMN quarantined INTEGER NOT NULL DEFAULT 0",
    "CREATE INDEX ix_session_evidence_t_ns ON session_evidence (t_ns, session_id)",
    "CREATE INDEX ix_session_evidence_box ON session_evidence (min_lat, max_lat, min_lon, "
    "max_lon)",
    "CREATE TABLE matched_confidences (session_id TEXT NOT NULL REFERENCES "
    "session_evidence(session_id), cls TEXT NOT NULL, confidence REAL NOT NULL)",
    "CREATE INDEX ix_matched_confidences_session ON matched_confidences (session_id)",
    "CREATE INDEX ix_matched_confidences_cls ON matched_confidences (cls)",
    "CREATE TABLE engine_state (key TEXT PRIMARY KEY, value TEXT NOT NULL)",
    "CREATE TABLE facing_cache (key TEXT PRIMARY KEY, sessions TEXT NOT NULL, t_ns INTEGER "
    "NOT NULL, session_id TEXT NOT NULL)",
), 6: (  # the objects' session sets as rows, appended by the incremental apply
    "CREATE TABLE object_sessions (object_id TEXT NOT NULL, kind TEXT NOT NULL, session_id "
    "TEXT NOT NULL, PRIMARY KEY (object_id, kind, session_id)) WITHOUT ROWID",
    "CREATE INDEX ix_object_sessions_session ON object_sessions (session_id)",
    *(f"INSERT INTO object_sessions SELECT o.object_id, '{k}', j.value FROM map_objects o, "
      f"json_each(o.{k}_by) j" for k in ("seen", "missed")),
    "ALTER TABLE map_objects DROP COLUMN seen_by",
    "ALTER TABLE map_objects DROP COLUMN missed_by",
)}
_BOX = "BETWEEN :min_lat AND :max_lat AND {p}lon BETWEEN :min_lon AND :max_lon"
DIALECT = Dialect(
    change_box="c.lat " + _BOX.format(p="c."), change_before_box="c.b_lat " + _BOX.format(p="c.b_"),
    change_h="c.h", object_box="lat " + _BOX.format(p=""), object_h="h",
    applied="r.applied_ns", time_param=lambda t: t)
_CHANGE_SQL = ("SELECT c.change_id, c.revision, r.session_id, r.applied_ns, c.object_id, "
               "c.cls, c.kind, c.lat, c.lon, c.h, c.b_lat, c.b_lon, c.b_h, c.a_lat, c.a_lon, "
               f"c.a_h, c.evidence, p.status AS review_state, p.proposal_id FROM {CHANGE_FROM}")
_PROPOSAL_SQL = ("SELECT proposal_id, change_id, revision, kind, object_id, status, version, "
                 "comment, created_ns, decided_ns, decided_by FROM change_proposals")
class SqliteMapStore:
    def __init__(self, path: str | Path, timeout_s: float = 60.0) -> None:
        self.path = str(path).removeprefix("sqlite:///")
        self.timeout_s = timeout_s
        c = sqlite3.connect(self.path, timeout=self.timeout_s, isolation_level=None)
        try:
            c.executescript(DDL)  # idempotent: IF NOT EXISTS; commits itself
            c.execute("BEGIN IMMEDIATE")
            c.execute("INSERT OR IGNORE INTO meta VALUES ('schema_version', '1')")
            version = int(c.execute("SELECT value FROM meta WHERE key = 'schema_version'")
                          .fetchone()[0])
            for v in range(version + 1, SCHEMA_VERSION + 1):
                for stmt in MIGRATIONS[v]:
                    c.execute(stmt)
                c.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'", (str(v),))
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
            if "locked" in str(exc) or "busy" in str(exc):
                raise TransientError(f"the map database {self.path} stayed locked for "
                                     f"{self.timeout_s:g} s: {exc}") from exc
            raise InfraError(f"map database {self.path}: {exc}", "infra.database") from exc
        except BaseException:
            if c.in_transaction:
                c.execute("ROLLBACK")
            raise
        finally:
            c.close()

    def schema_version(self) -> int:
        with self._conn() as c:
            return int(c.execute("SELECT value FROM meta WHERE key = 'schema_version'")
                       .fetchone()[0])

    # -- queries
    def objects_in(self, region: Region) -> list[MapObject]:
        with self._conn() as c:
            return SqliteTx(c).current_objects(region)

    def survey_objects_in(self, region: Region) -> list[MapObject]:
        with self._conn() as c:
            return SqliteTx(c).survey_objects(region)

    def candidates_in(self, region: Region) -> list[Candidate]:
        with self._conn() as c:
            rows = c.execute(f"SELECT payload FROM candidates WHERE {IN_REGION} ORDER BY obs_id",
                             region_params(region)).fetchall()
        return [candidate_from(json.loads(r[0])) for r in rows]

    def all_objects(self) -> list[MapObject]:
        with self._conn() as c:
            rows = c.execute(f"SELECT {COLS} FROM map_objects ORDER BY object_id").fetchall()
        return [row_object(r) for r in rows]

    def count(self) -> int:
        with self._conn() as c:
            return int(c.execute("SELECT count(*) FROM map_objects").fetchone()[0])

    # -- MapHistory
    def revisions(self) -> list[RevisionInfo]:
        with self._conn() as c:
            rows = c.execute("SELECT * FROM map_revisions ORDER BY revision").fetchall()
        return [revision_from(r) for r in rows]

    def revision_at(self, t_ns: int) -> int:
        with self._conn() as c:
            v = c.execute("SELECT max(revision) FROM map_revisions WHERE applied_ns <= ?",
                          (t_ns,)).fetchone()[0]
        return int(v or 0)

    def changes(self, where: ChangeFilter, limit: int | None = None,
                offset: int = 0) -> tuple[list[Change], int]:
        sql, p = change_where(where, DIALECT)
        with self._conn() as c:
            n = int(c.execute(f"SELECT count(*) FROM {count_from(where)} WHERE {sql}",
                              p).fetchone()[0])
            rows = c.execute(f"{_CHANGE_SQL} WHERE {sql} ORDER BY {change_order(where)} "
                             "LIMIT :lim OFFSET :off",
                             {**p, "lim": -1 if limit is None else limit,
                              "off": offset}).fetchall()
        return [change_from(r) for r in rows], n

    def change(self, change_id: int) -> Change | None:
        with self._conn() as c:
            r = c.execute(f"{_CHANGE_SQL} WHERE c.change_id = ?", (change_id,)).fetchone()
        return None if r is None else change_from(r)

    def object_history(self, object_id: str) -> list[Change]:
        return self.changes(ChangeFilter(actions=frozenset(ACTIONS), object_id=object_id))[0]

    def diff(self, rev_from: int, rev_to: int, box: Box | None = None) -> list[DiffEntry]:
        sql, p = diff_where(rev_from, rev_to, box, DIALECT)
        with self._conn() as c:
            rows = c.execute(f"{_CHANGE_SQL} WHERE {sql}", p).fetchall()
        return net_diff(published_changes(change_from(r) for r in rows), box)

    def objects(self, where: ObjectFilter, limit: int | None = None,
                offset: int = 0) -> tuple[list[StoredObject], int]:
        sql, p = object_where(where, DIALECT)
        with self._conn() as c:
            n = int(c.execute(f"SELECT count(*) FROM map_objects WHERE {sql}", p).fetchone()[0])
            rows = c.execute(f"SELECT {COLS}, source, revision, attributes, {OBJECT_REVIEW} FROM "
                             f"map_objects WHERE {sql} "
                             f"ORDER BY {object_order(where)} LIMIT :lim OFFSET :off",
                             {**p, "lim": -1 if limit is None else limit, "off": offset})
            return [stored_object(r) for r in rows.fetchall()], n

    def object(self, object_id: str) -> StoredObject | None:
        with self._conn() as c:
            r = c.execute(f"SELECT {COLS}, source, revision, attributes, {OBJECT_REVIEW} FROM "
                          f"map_objects WHERE object_id = ? AND {OBJECT_PUBLISHED}",
                          (object_id,)).fetchone()
        return None if r is None else stored_object(r)

    # -- MapReview
    def proposals(self, states: frozenset[str] | None = None, limit: int | None = None,
                  offset: int = 0) -> tuple[list[Proposal], int]:
        sql, p = proposal_states_where(states)
        with self._conn() as c:
            n = int(c.execute(f"SELECT count(*) FROM change_proposals WHERE {sql}",
                              p).fetchone()[0])
            rows = c.execute(f"{_PROPOSAL_SQL} WHERE {sql} ORDER BY proposal_id LIMIT :lim "
                             "OFFSET :off", {**p, "lim": -1 if limit is None else limit,
                                             "off": offset}).fetchall()
        return [proposal_from(r) for r in rows], n

    def proposal(self, proposal_id: int) -> Proposal | None:
        with self._conn() as c:
            r = c.execute(f"{_PROPOSAL_SQL} WHERE proposal_id = ?", (proposal_id,)).fetchone()
        return None if r is None else proposal_from(r)

    def decisions(self, proposal_id: int) -> list[Decision]:
        with self._conn() as c:
            rows = c.execute("SELECT * FROM review_decisions WHERE proposal_id = ? ORDER BY "
                             "decision_id", (proposal_id,)).fetchall()
        return [decision_from(r) for r in rows]

    def decide(self, proposal_id: int, action: str, reviewer: str, comment: str,
               if_version: int) -> Proposal:
        with self._conn(write=True) as c:
            r = c.execute(f"{_PROPOSAL_SQL} WHERE proposal_id = ?", (proposal_id,)).fetchone()
            if r is None:
                raise not_found(proposal_id)
            p = proposal_from(r)
            to = next_status(p, action, if_version)
            now = time.time_ns()
            o = c.execute(f"SELECT {COLS} FROM map_objects WHERE object_id = ?",
                          (p.object_id,)).fetchone()
            obj = None if o is None else row_object(o)
            rej = rejection(p.kind, to, obj, () if obj is None else (r[0] for r in c.execute(
                f"SELECT session_id FROM session_evidence WHERE {AROUND}", at_point(obj))))
            fb = None if rej is None else json.dumps(rejection_json(rej))
            n = c.execute("UPDATE change_proposals SET status = ?, version = version + 1, "
                          "comment = ?, decided_ns = ?, decided_by = ?, feedback = ? WHERE "
                          "proposal_id = ? AND version = ?",
                          (to, comment, now, reviewer, fb, proposal_id, if_version)).rowcount
            if n != 1:
                raise stale(p, if_version)
            status = engine_status_after(p.kind, p.status, to)
            if status is not None:
                c.execute("UPDATE map_objects SET status = ? WHERE object_id = ?",
                          (status, p.object_id))
            c.execute("INSERT INTO review_decisions (proposal_id, action, from_status, "
                      "to_status, comment, reviewer, decided_ns) VALUES (?, ?, ?, ?, ?, ?, ?)",
                      (proposal_id, action, p.status, to, comment, reviewer, now))
            r = c.execute(f"{_PROPOSAL_SQL} WHERE proposal_id = ?", (proposal_id,)).fetchone()
        return proposal_from(r)

    # -- writes
    def import_objects(self, objects: Iterable[MapObject],
                       attributes: Iterable[dict[str, Any]] | None = None) -> int:
        attrs = iter(attributes) if attributes is not None else None
        rows = ((o.object_id, o.cls, *o.llh, *o.llh,
                 json.dumps(next(attrs) if attrs is not None else {})) for o in objects)
        with self._conn(write=True) as c:
            cur = c.executemany(
                "INSERT INTO map_objects (object_id, cls, lat, lon, h, source, survey_lat, "
                "survey_lon, survey_h, attributes, status, support, misses) VALUES (?, ?, ?, "
                "?, ?, 'survey', ?, ?, ?, ?, 'active', 0, 0)", rows)
            return int(cur.rowcount)

    def refit_due(self, params: Params) -> bool:
        """Whether ``params.refit_every`` fast applies ran since the last refit."""
        with self._conn() as c:
            return refit_due(SqliteTx(c), params)

    def refit(self, params: Params, tolerance: float) -> RefitResult:
        """Refit the detection model and replay with it if it moved (hdmap.store.incremental)."""
        with self._conn(write=True) as c:
            return refit(SqliteTx(c), params, tolerance)

    def replayed(self, params: Params) -> list[MapObject]:
        """The map a replay from scratch gives with the stored model (nothing written)."""
        with self._conn(write=True) as c:
            return replay_from_scratch(SqliteTx(c), params).objects

    def apply(self, evidence: SessionEvidence, region: Region, params: Params,
              dry_run: bool = False, retries: int = 3) -> MapDiff:
        for attempt in range(retries):
            try:
                with self._conn(write=True) as c:
                    diff = apply_evidence(SqliteTx(c), evidence, region, params)
                    if dry_run:
                        raise DryRun(diff)  # rolls the transaction back
                    return diff
            except DryRun as done:
                return done.diff
            except TransientError:
                if attempt == retries - 1:
                    raise
        raise AssertionError("unreachable")
