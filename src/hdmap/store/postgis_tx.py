"""The transaction a PostGIS map update runs in (:class:`hdmap.store.apply.EvidenceTx` over
one connection: tile advisory locks, the evidence kept, the objects written) and the
rows it reads, for :mod:`hdmap.store.postgis`."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any

from sqlalchemy import Connection, text

from hdmap.mapping.feedback import Rejection
from hdmap.mapping.review import POLICY, policy_comment
from hdmap.mapping.types import Candidate, MapObject, SessionEvidence, ViewTrack, phone_made
from hdmap.ports import Region
from hdmap.store import codec, sql
from hdmap.store.apply import Revision, survey_state
from hdmap.store.history_sql import REJECTIONS_SQL, change_params, proposal_rows, rejection_row

TILE_DEG = 0.01  # advisory-lock tile: about 1.1 km north-south, 0.7 km east-west at 51 N
POSITION = "ST_Y(geom) AS lat, ST_X(geom) AS lon, ST_Z(geom) AS h"
SETS = ("jsonb_agg", "'[]'::jsonb")  # the session sets: JSON array aggregate, empty array
COLS = f"{sql.object_cols(*SETS)}, {POSITION}"
ENV = "ST_MakeEnvelope(:min_lon, :min_lat, :max_lon, :max_lat, 4326)"
POINT = "ST_SetSRID(ST_MakePoint(:lon, :lat, :h), 4326)"


def tiles(r: Region) -> list[int]:
    """Advisory-lock keys of the tiles a region covers, sorted."""
    i0, i1 = math.floor(r.min_lat / TILE_DEG), math.floor(r.max_lat / TILE_DEG)
    j0, j1 = math.floor(r.min_lon / TILE_DEG), math.floor(r.max_lon / TILE_DEG)
    return sorted((i + 9000) * 100_000 + (j + 18000)
                  for i in range(i0, i1 + 1) for j in range(j0, j1 + 1))


class PostgisTx:
    """:class:`hdmap.store.apply.EvidenceTx` over one connection in a transaction."""

    def __init__(self, conn: Connection) -> None:
        self.c = conn
        self.locked: set[int] = set()

    def lock(self, region: Region) -> None:
        for key in tiles(region):
            if key not in self.locked:
                self.c.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": key})
                self.locked.add(key)

    # -- the incremental apply (hdmap.store.incremental.IncrementalTx)
    def latest_session(self, region: Region) -> tuple[int, str] | None:
        r = self.c.execute(text(f"SELECT t_ns, session_id FROM session_evidence WHERE "
                                f"{sql.TOUCHING} ORDER BY t_ns DESC, session_id DESC LIMIT 1"),
                           sql.region_params(region)).first()
        return None if r is None else (int(r[0]), str(r[1]))

    def region_candidates(self, region: Region) -> list[Candidate]:
        # the payload as text: the driver would parse every row's JSON, cached or not
        return codec.cached_candidates(str(p) for p in self.c.execute(text(
            f"SELECT payload::text FROM candidates WHERE geom && {ENV} ORDER BY obs_id"),
            sql.region_params(region)).scalars())

    def engine_state(self, key: str) -> str | None:
        v = self.c.execute(text("SELECT value FROM engine_state WHERE key = :k"),
                           {"k": key}).scalar()
        return None if v is None else str(v)

    def set_engine_state(self, key: str, value: str) -> None:
        self.c.execute(text("INSERT INTO engine_state (key, value) VALUES (:k, :v) ON CONFLICT "
                            "(key) DO UPDATE SET value = excluded.value"), {"k": key, "v": value})

    def facing_cached(self, key: str) -> tuple[set[str], tuple[int, str]] | None:
        r = self.c.execute(text("SELECT sessions, t_ns, session_id FROM facing_cache WHERE "
                                "key = :k"), {"k": key}).first()
        return None if r is None else (set(r[0]), (int(r[1]), str(r[2])))

    def set_facing_cache(self, key: str, sessions: set[str], upto: tuple[int, str]) -> None:
        self.c.execute(text(
            "INSERT INTO facing_cache (key, sessions, t_ns, session_id) VALUES (:k, "
            "CAST(:v AS jsonb), :t, :s) ON CONFLICT (key) DO UPDATE SET sessions = "
            "excluded.sessions, t_ns = excluded.t_ns, session_id = excluded.session_id"),
            {"k": key, "v": json.dumps(sorted(sessions)), "t": upto[0], "s": upto[1]})

    def clear_facing_cache(self) -> None:
        self.c.execute(text("DELETE FROM facing_cache"))

    def sessions_around(self, lat: float, lon: float, exclude: str,
                        after: tuple[int, str] | None = None
                        ) -> list[tuple[str, ViewTrack]]:
        t, s = after if after is not None else (-1, "")
        out = []
        for sid, blob in self.c.execute(text(
                f"SELECT session_id, views FROM session_evidence WHERE {sql.AROUND} AND NOT "
                "quarantined AND views IS NOT NULL AND session_id <> :x AND (t_ns, session_id) > "
                "(:t, CAST(:s AS varchar)) ORDER BY session_id"),
                {"lat": lat, "lon": lon, "x": exclude, "t": t, "s": s}):
            v = codec.decode_views(bytes(blob))
            if v is not None:
                out.append((str(sid), v))
        return out

    def save_session_state(self, session_id: str, quarantined: bool,
                           matched: Sequence[tuple[str, float]]) -> None:
        self.c.execute(text("UPDATE session_evidence SET quarantined = :q WHERE session_id = :s"),
                       {"q": quarantined, "s": session_id})
        self.c.execute(text("DELETE FROM matched_confidences WHERE session_id = :s"),
                       {"s": session_id})
        if matched:
            self.c.execute(text("INSERT INTO matched_confidences (session_id, cls, confidence) "
                                "VALUES (:s, :c, :v)"),
                           [{"s": session_id, "c": c, "v": v} for c, v in matched])

    def evidence_extent(self) -> Region | None:
        r = self.c.execute(text("SELECT min(min_lat), min(min_lon), max(max_lat), "
                                "max(max_lon) FROM session_evidence")).first()
        return None if r is None or r[0] is None else Region(*(float(x) for x in r))

    def has_session(self, session_id: str) -> bool:
        return self.c.execute(text("SELECT 1 FROM session_evidence WHERE session_id = :s"),
                              {"s": session_id}).first() is not None

    def save_evidence(self, evidence: SessionEvidence, region: Region) -> None:
        self.c.execute(text(
            "INSERT INTO session_evidence (session_id, t_ns, min_lat, min_lon, max_lat, "
            "max_lon, views, visible_ids) VALUES (:s, :t, :min_lat, :min_lon, :max_lat, "
            ":max_lon, :v, CAST(:vis AS jsonb))"),
            sql.evidence_params(evidence, region))
        if evidence.observations:
            self.c.execute(text(
                f"INSERT INTO observations (obs_id, session_id, cls, geom, t_ns, payload) VALUES "
                f"(:id, :s, :cls, {POINT}, :t, CAST(:p AS jsonb))"),
                [{"id": o.obs_id, "s": o.session_id, "cls": o.cls, "lat": o.llh[0],
                  "lon": o.llh[1], "h": o.llh[2], "t": o.t_ns,
                  "p": json.dumps(codec.observation_payload(o))} for o in evidence.observations])

    def evidence_touching(self, region: Region) -> list[tuple[SessionEvidence, Region]]:
        rows = self.c.execute(text(
            "SELECT session_id, t_ns, min_lat, min_lon, max_lat, max_lon, views, visible_ids "
            "FROM session_evidence WHERE min_lat <= :max_lat AND max_lat >= :min_lat AND "
            "min_lon <= :max_lon AND max_lon >= :min_lon ORDER BY t_ns, session_id"),
            sql.region_params(region)).mappings().all()
        if not rows:
            return []
        obs: dict[str, list[Any]] = {r["session_id"]: [] for r in rows}
        for sid, p in self.c.execute(text(
                "SELECT session_id, payload FROM observations WHERE session_id = ANY(:ids) "
                "ORDER BY obs_id"), {"ids": list(obs)}):
            obs[sid].append(codec.observation_from(p))
        return [(SessionEvidence(r["session_id"], int(r["t_ns"]), tuple(obs[r["session_id"]]),
                                 frozenset(r["visible_ids"]), codec.decode_views(r["views"])),
                 Region(r["min_lat"], r["min_lon"], r["max_lat"], r["max_lon"])) for r in rows]

    def rejections(self) -> list[Rejection]:
        return [rejection_row(r) for r in self.c.execute(text(REJECTIONS_SQL)).mappings()]

    def survey_objects(self, region: Region) -> list[MapObject]:
        rows = self.c.execute(text(
            "SELECT object_id, cls, ST_Y(survey_geom) AS lat, ST_X(survey_geom) AS lon, "
            f"ST_Z(survey_geom) AS h FROM map_objects WHERE source = 'survey' AND "
            f"survey_geom && {ENV} ORDER BY object_id"), sql.region_params(region)).mappings()
        return [survey_state(MapObject(r["object_id"], r["cls"], (r["lat"], r["lon"], r["h"])))
                for r in rows]

    def current_objects(self, region: Region) -> list[MapObject]:
        rows = self.c.execute(text(f"SELECT {COLS} FROM map_objects WHERE geom && {ENV} "
                                   "ORDER BY object_id"), sql.region_params(region))
        return [sql.row_object(r) for r in rows.mappings().all()]

    def objects_among(self, region: Region, sessions: set[str]) -> list[MapObject]:
        """The region's objects with their session sets cut to ``sessions`` (the rows of
        those sessions, by the session index)."""
        bare = sql.object_cols(*SETS, bare=True)
        rows = self.c.execute(text(f"SELECT {bare}, {POSITION} FROM map_objects WHERE "
                                   f"geom && {ENV} ORDER BY object_id"),
                              sql.region_params(region))
        objs = [sql.row_object(r) for r in rows.mappings().all()]
        sets = self.c.execute(text(
            "SELECT object_id, kind, session_id FROM object_sessions WHERE session_id = "
            "ANY(CAST(:only AS text[]))"), {"only": sorted(sessions)}).all()
        return codec.with_sessions(objs, sets)

    def seen_among(self, object_id: str, sessions: set[str]) -> set[str]:
        return {str(r[0]) for r in self.c.execute(text(
            "SELECT session_id FROM object_sessions WHERE object_id = :o AND kind = 'seen' "
            "AND session_id = ANY(CAST(:s AS text[]))"), {"o": object_id, "s": sorted(sessions)})}

    def write_state(self, region: Region, objects: list[MapObject],
                    candidates: list[Candidate], revision: Revision,
                    changed: set[str] | None = None) -> None:
        """Replace the region's objects and candidates (``changed`` given: write only those
        objects, the others in ``objects`` being as stored) and record the revision."""
        rp = sql.region_params(region)
        rev = int(self.c.execute(text(
            "INSERT INTO map_revisions (session_id, t_ns, applied_ns, n_adds, n_deletes, "
            "n_moves, n_keeps) VALUES (:s, :t, :at, :a, :d, :m, :k) RETURNING revision"),
            {"s": revision.session_id, "t": revision.t_ns, "at": revision.applied_ns,
             "a": revision.count("add"), "d": revision.count("delete"),
             "m": revision.count("move"), "k": revision.n_keeps}).scalar_one())
        touched = {r.object_id for r in revision.records}
        old_rev: dict[str, int] = {
            str(k): int(v) for k, v in self.c.execute(text(
                f"SELECT object_id, revision FROM map_objects WHERE geom && {ENV}"), rp)}
        if changed is None:  # the sets rewritten whole (they can shrink on a replay)
            self.c.execute(text("DELETE FROM object_sessions WHERE object_id IN (SELECT "
                                f"object_id FROM map_objects WHERE geom && {ENV}) OR "
                                "object_id = ANY(:ids)"),
                           {**rp, "ids": [o.object_id for o in objects]})
            self.c.execute(text(f"DELETE FROM map_objects WHERE source = 'phone' AND "
                                f"geom && {ENV}"), rp)
        else:  # the sets only grow on the fast path: their new rows appended
            objects = [o for o in objects if o.object_id in changed]
            gone = [o.object_id for o in objects if phone_made(o.object_id)]
            if gone:
                self.c.execute(text("DELETE FROM map_objects WHERE source = 'phone' AND "
                                    "object_id = ANY(:ids)"), {"ids": gone})
        # the candidates as a difference by id (a candidate is its observation, which never
        # changes): the pending pile grows with the sessions, what one changes does not
        kept = {str(r[0]) for r in self.c.execute(text(
            f"SELECT obs_id FROM candidates WHERE geom && {ENV}"), rp)}
        fresh = {c.observation.obs_id for c in candidates}
        if kept - fresh:
            self.c.execute(text("DELETE FROM candidates WHERE obs_id = ANY(:ids)"),
                           {"ids": sorted(kept - fresh)})
        candidates = [c for c in candidates if c.observation.obs_id not in kept]
        sets = codec.session_rows(objects)
        if sets:
            self.c.execute(text("INSERT INTO object_sessions (object_id, kind, session_id) "
                                "VALUES (:o, :k, :s) ON CONFLICT DO NOTHING"),
                           [{"o": o, "k": k, "s": sid} for o, k, sid in sets])

        def row(o: MapObject) -> dict[str, Any]:
            return codec.object_row(o, rev if o.object_id in touched
                                    else old_rev.get(o.object_id, rev))

        survey = [row(o) for o in objects if not phone_made(o.object_id)]
        phone = [row(o) for o in objects if phone_made(o.object_id)]
        if survey:
            self.c.execute(text(
                "UPDATE map_objects SET status = :status, first_seen_ns = :first_seen_ns, "
                "last_seen_ns = :last_seen_ns, support = :support, misses = :misses, "
                f"geom = {POINT}, existence_llr = :existence_llr, revision = :rev "
                "WHERE object_id = :object_id"), survey)
        if phone:
            self.c.execute(text(
                "INSERT INTO map_objects (object_id, cls, geom, source, attributes, status, "
                "first_seen_ns, last_seen_ns, support, misses, revision, existence_llr) "
                f"VALUES (:object_id, :cls, {POINT}, 'phone', '{{}}', :status, "
                ":first_seen_ns, :last_seen_ns, :support, :misses, :rev, :existence_llr)"),
                phone)
        if candidates:
            self.c.execute(text(
                "INSERT INTO candidates (obs_id, session_id, cls, geom, payload) VALUES "
                f"(:id, :s, :cls, {POINT}, CAST(:p AS jsonb))"),
                [{"id": c.observation.obs_id, "s": c.observation.session_id,
                  "cls": c.observation.cls, "lat": c.observation.llh[0],
                  "lon": c.observation.llh[1], "h": c.observation.llh[2],
                  "p": json.dumps(codec.observation_payload(c.observation))} for c in candidates])
        if revision.records:
            self.c.execute(text(
                "INSERT INTO map_changes (revision, object_id, kind, cls, geom, before_geom, "
                "after_geom, evidence) VALUES (:rev, :object_id, :kind, :cls, "
                f"{POINT}, {_maybe_point('b_')}, {_maybe_point('a_')}, "
                "CAST(:evidence AS jsonb))"),
                [change_params(rev, r) for r in revision.records])
        proposals = proposal_rows(rev, revision.records)
        if proposals:
            now = revision.applied_ns
            self.c.execute(text(
                "INSERT INTO change_proposals (change_id, revision, kind, object_id, status, "
                "version, created_ns, decided_ns, decided_by) SELECT c.change_id, c.revision, "
                "c.kind, c.object_id, :status, 1, :now, CAST(:decided AS bigint), "
                "CAST(:who AS varchar) FROM map_changes c "
                "WHERE c.revision = :rev AND c.object_id = :object_id"),
                [{**p, "now": now, "decided": None if p["status"] == "pending" else now,
                  "who": None if p["status"] == "pending" else POLICY}
                 for p in proposals])
            self.c.execute(text(
                "INSERT INTO review_decisions (proposal_id, action, from_status, to_status, "
                "comment, reviewer, decided_ns) SELECT proposal_id, 'auto_apply', NULL, "
                "'auto_applied', :c, :who, :now FROM change_proposals WHERE revision = :rev "
                "AND status = 'auto_applied'"),
                {"c": policy_comment(), "who": POLICY, "now": now, "rev": rev})


def _maybe_point(p: str) -> str:
    return (f"CASE WHEN CAST(:{p}lat AS float8) IS NULL THEN NULL ELSE ST_SetSRID(ST_MakePoint("
            f":{p}lon, :{p}lat, :{p}h), 4326) END")
