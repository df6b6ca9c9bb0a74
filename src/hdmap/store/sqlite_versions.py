"""The SQLite store's history, as Alembic's versions are PostGIS's: the DDL that made a
version 1 file and the steps that took a file from version N - 1 to N, frozen as they ran.
Since version 6 there are no hand-written steps: :func:`hdmap.store.sqlite_schema.converge`
brings every file to the DDL generated from :mod:`hdmap.store.schema`, with :data:`FILLS`
for the columns its old rows lack and :data:`MOVES` for data a rebuild would drop."""

from __future__ import annotations

import sqlite3

from hdmap.store.sqlite_schema import converge, ddl, sqlite_metadata, table_ddl

# 6: the tables generated from hdmap.store.schema; 7: the objects' session sets as rows
SCHEMA_VERSION = 8  # 8: ix_map_changes_geom leaves the keeps out (partial)
LAST_STEP = 5  # the last hand-written step (MIGRATIONS); later versions converge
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
)}

# version 6: the columns PostGIS had and the file lacked, from what the file kept (an
# observation's and a candidate's payload hold its class, position and time)
FILLS: dict[tuple[str, str], str] = {
    ("observations", "cls"): "json_extract(payload, '$.cls')",
    ("observations", "lat"): "json_extract(payload, '$.llh[0]')",
    ("observations", "lon"): "json_extract(payload, '$.llh[1]')",
    ("observations", "h"): "json_extract(payload, '$.llh[2]')",
    ("observations", "t_ns"): "json_extract(payload, '$.t_ns')",
    ("candidates", "h"): "json_extract(payload, '$.llh[2]')",
}


# data a rebuild would drop, moved before :func:`converge` on a file older than the version
# that still has the old column (table, column): the table it goes to (created from the
# schema first) and its statements over the old file
MOVES: dict[int, tuple[tuple[str, str], str, tuple[str, ...]]] = {
    7: (("map_objects", "seen_by"), "object_sessions", tuple(  # the JSON lists as rows
        f"INSERT OR IGNORE INTO object_sessions (object_id, kind, session_id) SELECT "
        f"o.object_id, '{k}', j.value FROM map_objects o, json_each(o.{k}_by) j"
        for k in ("seen", "missed"))),
}


def _move(c: sqlite3.Connection, version: int) -> None:
    """Run the :data:`MOVES` of the versions after ``version``."""
    for v in sorted(MOVES):
        if v <= version:
            continue
        (old_table, old_column), table, stmts = MOVES[v]
        if old_column not in {str(r[1]) for r in c.execute(f"PRAGMA table_info({old_table})")}:
            continue
        c.execute(table_ddl(sqlite_metadata().tables[table]).replace(
            "CREATE TABLE ", "CREATE TABLE IF NOT EXISTS ", 1))
        for stmt in stmts:
            c.execute(stmt)


def upgrade(c: sqlite3.Connection) -> int:
    """Bring the file on ``c`` (in a write transaction) to :data:`SCHEMA_VERSION`: a new file
    gets the generated DDL; an older one its frozen steps, its :data:`MOVES`, then
    :func:`converge` (which also gives a current file any table or column added to the
    schema since). Returns the version the file had (0: new)."""
    if c.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'meta'"
                 ).fetchone() is None:
        for stmt in ddl():
            c.execute(stmt)
        c.execute("INSERT INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
        return 0
    row = c.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
    if row is None:  # a version 1 file stored its version after its tables
        c.execute("INSERT INTO meta VALUES ('schema_version', '1')")
    version = 1 if row is None else int(row[0])
    for v in range(version + 1, LAST_STEP + 1):
        for stmt in MIGRATIONS[v]:
            c.execute(stmt)
    _move(c, version)
    converge(c, FILLS)
    if version != SCHEMA_VERSION:
        c.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'",
                  (str(SCHEMA_VERSION),))
    return version
