"""The transaction a SQLite map update runs in (:class:`hdmap.store.apply.EvidenceTx` over
one connection: the evidence kept, the objects written) and the rows it reads, for
:mod:`hdmap.store.sqlite`."""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Sequence

from hdmap.mapping.feedback import Rejection
from hdmap.mapping.review import POLICY, policy_comment
from hdmap.mapping.types import Candidate, MapObject, SessionEvidence, ViewTrack, phone_made
from hdmap.ports import Region
from hdmap.store import codec, sql
from hdmap.store.apply import Revision, survey_state
from hdmap.store.history_sql import REJECTIONS_SQL, change_params, proposal_rows, rejection_row

SETS = ("json_group_array", "'[]'")  # the session sets: JSON array aggregate, empty array
COLS = f"{sql.object_cols(*SETS)}, lat, lon, h"
IN_REGION = "lat BETWEEN :min_lat AND :max_lat AND lon BETWEEN :min_lon AND :max_lon"
TOUCHING_S = ("s.min_lat <= :max_lat AND s.max_lat >= :min_lat AND s.min_lon <= :max_lon AND "
              "s.max_lon >= :min_lon")


class SqliteTx:
    def __init__(self, conn: sqlite3.Connection) -> None:
        self.c = conn

    # -- the incremental apply (hdmap.store.incremental.IncrementalTx)
    def lock(self, region: Region) -> None:
        """Nothing to do: the write transaction holds the whole file."""

    def latest_session(self, region: Region) -> tuple[int, str] | None:
        # newest first down the time index, stopping at the first session touching the
        # region (left to itself the planner takes the box index and sorts every session
        # that ever touched it); a region last seen long ago walks the newer sessions
        # elsewhere, a row lookup each
        r = self.c.execute("SELECT t_ns, session_id FROM session_evidence INDEXED BY "
                           f"ix_session_evidence_t_ns WHERE {sql.TOUCHING} "
                           "ORDER BY t_ns DESC, session_id DESC LIMIT 1",
                           sql.region_params(region)).fetchone()
        return None if r is None else (int(r[0]), str(r[1]))

    def region_candidates(self, region: Region) -> list[Candidate]:
        return codec.cached_candidates(str(r[0]) for r in self.c.execute(
            f"SELECT payload FROM candidates WHERE {IN_REGION} ORDER BY obs_id",
            sql.region_params(region)))

    def engine_state(self, key: str) -> str | None:
        r = self.c.execute("SELECT value FROM engine_state WHERE key = ?", (key,)).fetchone()
        return None if r is None else str(r[0])

    def set_engine_state(self, key: str, value: str) -> None:
        self.c.execute("INSERT INTO engine_state (key, value) VALUES (?, ?) ON CONFLICT (key) "
                       "DO UPDATE SET value = excluded.value", (key, value))

    def facing_cached(self, key: str) -> tuple[set[str], tuple[int, str]] | None:
        r = self.c.execute("SELECT sessions, t_ns, session_id FROM facing_cache WHERE key = ?",
                           (key,)).fetchone()
        return None if r is None else (set(json.loads(r[0])), (int(r[1]), str(r[2])))

    def set_facing_cache(self, key: str, sessions: set[str], upto: tuple[int, str]) -> None:
        self.c.execute("INSERT INTO facing_cache (key, sessions, t_ns, session_id) VALUES "
                       "(?, ?, ?, ?) ON CONFLICT (key) DO "
                       "UPDATE SET sessions = excluded.sessions, t_ns = excluded.t_ns, "
                       "session_id = excluded.session_id",
                       (key, json.dumps(sorted(sessions)), upto[0], upto[1]))

    def clear_facing_cache(self) -> None:
        self.c.execute("DELETE FROM facing_cache")

    def sessions_around(self, lat: float, lon: float, exclude: str,
                        after: tuple[int, str] | None = None
                        ) -> list[tuple[str, ViewTrack]]:
        t, s = after if after is not None else (-1, "")
        out = []
        for sid, blob in self.c.execute(
                f"SELECT session_id, views FROM session_evidence WHERE {sql.AROUND} AND "
                "quarantined = 0 AND views IS NOT NULL AND session_id != :x AND "
                "(t_ns > :t OR (t_ns = :t AND session_id > :s)) ORDER BY session_id",
                {"lat": lat, "lon": lon, "x": exclude, "t": t, "s": s}):
            v = codec.decode_views(blob)
            if v is not None:
                out.append((str(sid), v))
        return out

    def save_session_state(self, session_id: str, quarantined: bool,
                           matched: Sequence[tuple[str, float]]) -> None:
        self.c.execute("UPDATE session_evidence SET quarantined = ? WHERE session_id = ?",
                       (int(quarantined), session_id))
        self.c.execute("DELETE FROM matched_confidences WHERE session_id = ?", (session_id,))
        self.c.executemany("INSERT INTO matched_confidences (session_id, cls, confidence) "
                           "VALUES (?, ?, ?)",
                           [(session_id, c, conf) for c, conf in matched])

    def evidence_extent(self) -> Region | None:
        r = self.c.execute("SELECT min(min_lat), min(min_lon), max(max_lat), max(max_lon) "
                           "FROM session_evidence").fetchone()
        return None if r is None or r[0] is None else Region(*(float(x) for x in r))

    def has_session(self, session_id: str) -> bool:
        return self.c.execute("SELECT 1 FROM session_evidence WHERE session_id = ?",
                              (session_id,)).fetchone() is not None

    def save_evidence(self, evidence: SessionEvidence, region: Region) -> None:
        self.c.execute(
            "INSERT INTO session_evidence (session_id, t_ns, min_lat, min_lon, max_lat, "
            "max_lon, views, visible_ids) VALUES (:s, :t, :min_lat, :min_lon, :max_lat, "
            ":max_lon, :v, :vis)",
            sql.evidence_params(evidence, region))
        self.c.executemany(
            "INSERT INTO observations (obs_id, session_id, cls, lat, lon, h, t_ns, payload) "
            "VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            [(o.obs_id, o.session_id, o.cls, *o.llh, o.t_ns,
              json.dumps(codec.observation_payload(o))) for o in evidence.observations])

    def evidence_touching(self, region: Region) -> list[tuple[SessionEvidence, Region]]:
        rows = self.c.execute(
            "SELECT * FROM session_evidence WHERE min_lat <= :max_lat AND max_lat >= :min_lat "
            "AND min_lon <= :max_lon AND max_lon >= :min_lon ORDER BY t_ns, session_id",
            sql.region_params(region)).fetchall()
        out = []
        for r in rows:
            obs = tuple(codec.observation_from(json.loads(p[0])) for p in self.c.execute(
                "SELECT payload FROM observations WHERE session_id = ? ORDER BY obs_id",
                (r["session_id"],)))
            out.append((SessionEvidence(r["session_id"], int(r["t_ns"]), obs,
                                        frozenset(json.loads(r["visible_ids"])),
                                        codec.decode_views(r["views"])),
                        Region(r["min_lat"], r["min_lon"], r["max_lat"], r["max_lon"])))
        return out

    def rejections(self) -> list[Rejection]:
        return [rejection_row(r) for r in self.c.execute(REJECTIONS_SQL).fetchall()]

    def survey_objects(self, region: Region) -> list[MapObject]:
        rows = self.c.execute(
            "SELECT object_id, cls, survey_lat, survey_lon, survey_h FROM map_objects WHERE "
            "source = 'survey' AND survey_lat BETWEEN :min_lat AND :max_lat AND survey_lon "
            "BETWEEN :min_lon AND :max_lon ORDER BY object_id",
            sql.region_params(region)).fetchall()
        return [survey_state(MapObject(r[0], r[1], (r[2], r[3], r[4]))) for r in rows]

    def current_objects(self, region: Region) -> list[MapObject]:
        rows = self.c.execute(
            f"SELECT {COLS} FROM map_objects WHERE {IN_REGION} ORDER BY object_id",
            sql.region_params(region)).fetchall()
        return [sql.row_object(r) for r in rows]

    def objects_among(self, region: Region, sessions: set[str]) -> list[MapObject]:
        """The region's objects with their session sets cut to ``sessions``: the rows of
        those sessions (by the session index: as many as they saw, not as the objects'
        sessions so far)."""
        rows = self.c.execute(
            f"SELECT {sql.object_cols(*SETS, bare=True)}, lat, lon, h FROM map_objects WHERE "
            f"{IN_REGION} ORDER BY object_id", sql.region_params(region)).fetchall()
        sets = self.c.execute(
            "SELECT object_id, kind, session_id FROM object_sessions WHERE session_id IN "
            "(SELECT value FROM json_each(?))", (json.dumps(sorted(sessions)),)).fetchall()
        return codec.with_sessions([sql.row_object(r) for r in rows], sets)

    def seen_among(self, object_id: str, sessions: set[str]) -> set[str]:
        return {str(r[0]) for r in self.c.execute(
            "SELECT session_id FROM object_sessions WHERE object_id = ? AND kind = 'seen' AND "
            "session_id IN (SELECT value FROM json_each(?))",
            (object_id, json.dumps(sorted(sessions))))}

    def write_state(self, region: Region, objects: list[MapObject],
                    candidates: list[Candidate], revision: Revision,
                    changed: set[str] | None = None) -> None:
        """Replace the region's objects and candidates (``changed`` given: write only those
        objects, the others in ``objects`` being as stored) and record the revision."""
        cur = self.c.execute(
            "INSERT INTO map_revisions (session_id, t_ns, applied_ns, n_adds, n_deletes, "
            "n_moves, n_keeps) VALUES (?, ?, ?, ?, ?, ?, ?)",
            (revision.session_id, revision.t_ns, revision.applied_ns, revision.count("add"),
             revision.count("delete"), revision.count("move"), revision.n_keeps))
        rev = int(cur.lastrowid or 0)
        touched = {r.object_id for r in revision.records}
        rp = sql.region_params(region)
        old_rev = dict(self.c.execute(
            f"SELECT object_id, revision FROM map_objects WHERE {IN_REGION}", rp).fetchall())
        if changed is None:  # the sets rewritten whole (they can shrink on a replay)
            self.c.execute("DELETE FROM object_sessions WHERE object_id IN (SELECT object_id "
                           f"FROM map_objects WHERE {IN_REGION})", rp)
            self.c.executemany("DELETE FROM object_sessions WHERE object_id = ?",
                               [(o.object_id,) for o in objects])
            self.c.execute(f"DELETE FROM map_objects WHERE source = 'phone' AND {IN_REGION}", rp)
        else:  # the sets only grow on the fast path: their new rows appended
            objects = [o for o in objects if o.object_id in changed]
            self.c.executemany("DELETE FROM map_objects WHERE source = 'phone' AND object_id = ?",
                               [(o.object_id,) for o in objects if phone_made(o.object_id)])
        self.c.executemany("INSERT OR IGNORE INTO object_sessions VALUES (?, ?, ?)",
                           codec.session_rows(objects))
        # the candidates as a difference by id (a candidate is its observation, which never
        # changes): the pending pile grows with the sessions, what one changes does not
        kept = {str(r[0]) for r in self.c.execute(
            f"SELECT obs_id FROM candidates WHERE {IN_REGION}", rp)}
        fresh = {c.observation.obs_id for c in candidates}
        self.c.executemany("DELETE FROM candidates WHERE obs_id = ?",
                           [(i,) for i in sorted(kept - fresh)])
        candidates = [c for c in candidates if c.observation.obs_id not in kept]
        rows = [codec.object_row(o, rev if o.object_id in touched
                                 else old_rev.get(o.object_id, rev)) for o in objects]
        self.c.executemany(
            "UPDATE map_objects SET status = :status, first_seen_ns = :first_seen_ns, "
            "last_seen_ns = :last_seen_ns, support = :support, misses = :misses, "
            "lat = :lat, lon = :lon, h = :h, "
            "existence_llr = :existence_llr, revision = :rev "
            "WHERE object_id = :object_id AND source = 'survey'",
            [r for r in rows if not phone_made(r["object_id"])])
        self.c.executemany(
            "INSERT INTO map_objects (object_id, cls, lat, lon, h, source, attributes, "
            "status, first_seen_ns, last_seen_ns, support, misses, revision, existence_llr) "
            "VALUES (:object_id, :cls, :lat, :lon, :h, 'phone', '{}', :status, :first_seen_ns, "
            ":last_seen_ns, :support, :misses, :rev, :existence_llr)",
            [r for r in rows if phone_made(r["object_id"])])
        self.c.executemany(
            "INSERT INTO candidates (obs_id, session_id, cls, lat, lon, h, payload) VALUES "
            "(?, ?, ?, ?, ?, ?, ?)",
            [(c.observation.obs_id, c.observation.session_id, c.observation.cls,
              *c.observation.llh, json.dumps(codec.observation_payload(c.observation)))
             for c in candidates])
        self.c.executemany(
            "INSERT INTO map_changes (revision, object_id, kind, cls, lat, lon, h, b_lat, "
            "b_lon, b_h, a_lat, a_lon, a_h, evidence) VALUES (:rev, :object_id, :kind, :cls, "
            ":lat, :lon, :h, :b_lat, :b_lon, :b_h, :a_lat, :a_lon, :a_h, :evidence)",
            [change_params(rev, r) for r in revision.records])
        now = time.time_ns()
        self.c.executemany(
            "INSERT INTO change_proposals (change_id, revision, kind, object_id, status, "
            "version, created_ns, decided_ns, decided_by) SELECT c.change_id, c.revision, "
            "c.kind, c.object_id, :status, 1, :now, CASE WHEN :status = 'pending' THEN NULL "
            "ELSE :now END, CASE WHEN :status = 'pending' THEN NULL ELSE :who END FROM "
            "map_changes c WHERE c.revision = :rev AND c.object_id = :object_id",
            [{**p, "now": now, "who": POLICY} for p in proposal_rows(rev, revision.records)])
        self.c.execute(
            "INSERT INTO review_decisions (proposal_id, action, from_status, to_status, "
            "comment, reviewer, decided_ns) SELECT proposal_id, 'auto_apply', NULL, "
            "'auto_applied', ?, ?, ? FROM change_proposals WHERE revision = ? AND status = "
            "'auto_applied'", (policy_comment(), POLICY, now, rev))
