"""The SQL both database stores share for the map's history: change rows to bind, rows back
to :class:`hdmap.mapping.history.Change`, and WHERE clauses built from the filters. A
:class:`Dialect` says how each store spells a box and a height (SQLite: lat / lon columns;
PostGIS: GiST ``&&``); times are Unix ns on both."""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from hdmap.mapping import history as mh
from hdmap.mapping.feedback import Rejection
from hdmap.mapping.review import Decision, Proposal, initial_status, rejection_from
from hdmap.store.schema import NOT_KEEP

# selected columns of a change, aliased the same on both stores: c = map_changes,
# r = map_revisions, p = change_proposals (left join); positions as lat / lon / h (the
# change's), b_* (before), a_* (after)
CHANGE_KEYS = ("change_id", "revision", "session_id", "applied_ns", "object_id", "cls", "kind",
               "lat", "lon", "h", "b_lat", "b_lon", "b_h", "a_lat", "a_lon", "a_h", "evidence",
               "review_state", "proposal_id")
CHANGE_FROM = ("map_changes c JOIN map_revisions r ON r.revision = c.revision LEFT JOIN "
               "change_proposals p ON p.change_id = c.change_id")
# an object's proposal that counts: a pending one, else the latest
_REVIEW_ROW = ("FROM change_proposals p WHERE p.object_id = map_objects.object_id ORDER BY "
               "(p.status = 'pending') DESC, p.proposal_id DESC LIMIT 1")
# its state and kind (hdmap.mapping.review.published_status reads them)
OBJECT_REVIEW = (f"(SELECT p.status {_REVIEW_ROW}) AS review_state, "
                 f"(SELECT p.kind {_REVIEW_ROW}) AS review_action")
# on the published map: every object but one whose add a reviewer rejected
OBJECT_PUBLISHED = (f"COALESCE((SELECT p.status || ':' || p.kind {_REVIEW_ROW}), '') <> "
                    "'rejected:add'")
# the rejections the engine learns from (hdmap.mapping.feedback)
REJECTIONS_SQL = ("SELECT object_id, kind, feedback FROM change_proposals WHERE status = "
                  "'rejected' AND feedback IS NOT NULL ORDER BY proposal_id")


# a proposal and a decision, the same columns on both stores
PROPOSAL_SQL = ("SELECT proposal_id, change_id, revision, kind, object_id, status, version, "
                "comment, created_ns, decided_ns, decided_by FROM change_proposals")
DECISION_SQL = ("SELECT decision_id, proposal_id, action, from_status, to_status, comment, "
                "reviewer, decided_ns FROM review_decisions")


def change_sql(positions: str) -> str:
    """The SELECT of :data:`CHANGE_KEYS`, ``positions`` the lat / lon / h, b_* and a_*."""
    return (f"SELECT c.change_id, c.revision, r.session_id, r.applied_ns, c.object_id, c.cls, "
            f"c.kind, {positions}, c.evidence, p.status AS review_state, p.proposal_id FROM "
            f"{CHANGE_FROM}")


@dataclass(frozen=True, slots=True)
class Dialect:
    """How a store spells what the schema's one truth leaves to it: positions (PostGIS
    PointZ, SQLite lat / lon / h columns), a JSON parameter, and a LIMIT of no limit."""

    change_box: str  # the change's position inside :min_lat.. :max_lon
    change_before_box: str  # the change's position before inside the box
    change_h: str  # the height of the change's position
    object_box: str  # a map object inside the box
    object_h: str
    object_cols: str  # a map object's columns (positions as lat, lon, h)
    change_sql: str  # change_sql(...) of the store
    json_param: Callable[[str], str]  # the parameter :name as JSON
    unlimited: int | None  # LIMIT of all rows


def evidence_json(e: mh.Evidence) -> str:
    return json.dumps({"sessions": list(e.sessions), "support": e.support, "misses": e.misses,
                       "first_seen_ns": e.first_seen_ns, "last_seen_ns": e.last_seen_ns,
                       "confidence": e.confidence})


def evidence_from(v: str | Mapping[str, Any] | None) -> mh.Evidence:
    d: Mapping[str, Any] = json.loads(v) if isinstance(v, str) else (v or {})
    return mh.Evidence(tuple(d.get("sessions", ())), int(d.get("support", 0)),
                    int(d.get("misses", 0)), d.get("first_seen_ns"), d.get("last_seen_ns"),
                    float(d.get("confidence", 0.5)))


def change_params(rev: int, r: mh.ChangeRecord) -> dict[str, Any]:
    """Bind parameters of one change row: its position (lat, lon, h), before and after
    (``None`` each when absent) and the evidence as JSON text."""
    b, a, p = r.before, r.after, r.position
    return {"rev": rev, "object_id": r.object_id, "cls": r.cls, "kind": r.action,
            "lat": p[0], "lon": p[1], "h": p[2],
            "b_lat": b[0] if b else None, "b_lon": b[1] if b else None,
            "b_h": b[2] if b else None, "a_lat": a[0] if a else None,
            "a_lon": a[1] if a else None, "a_h": a[2] if a else None,
            "evidence": evidence_json(r.evidence)}


def _llh(lat: Any, lon: Any, h: Any) -> mh.Llh | None:
    return None if lat is None else (float(lat), float(lon), float(h))


def change_from(r: Any) -> mh.Change:
    """A change from a row with :data:`CHANGE_KEYS` (sqlite3.Row or a SQLAlchemy mapping)."""
    at = _llh(r["lat"], r["lon"], r["h"])
    rec = mh.ChangeRecord(r["object_id"], r["cls"] or "", r["kind"], at or (0.0, 0.0, 0.0),
                       _llh(r["b_lat"], r["b_lon"], r["b_h"]),
                       _llh(r["a_lat"], r["a_lon"], r["a_h"]), evidence_from(r["evidence"]))
    pid = r["proposal_id"]
    return mh.Change(int(r["change_id"]), int(r["revision"]), r["session_id"],
                  int(r["applied_ns"] or 0), rec, r["review_state"] or "auto_applied",
                  None if pid is None else int(pid))


def revision_from(r: Any) -> mh.RevisionInfo:
    return mh.RevisionInfo(int(r["revision"]), r["session_id"], int(r["t_ns"]),
                        int(r["applied_ns"] or 0), int(r["n_adds"]), int(r["n_deletes"]),
                        int(r["n_moves"]), int(r["n_keeps"]))


def _box_params(b: mh.Box) -> dict[str, float]:
    return {"min_lat": b.min_lat, "min_lon": b.min_lon, "max_lat": b.max_lat,
            "max_lon": b.max_lon}


def _in_box(b: mh.Box, box_sql: str, h_sql: str, parts: list[str], p: dict[str, Any]) -> None:
    """Add the box (and its heights, when given) to a WHERE's ``parts`` and ``p``."""
    parts.append(box_sql)
    p.update(_box_params(b))
    if b.min_h is not None and b.max_h is not None:
        parts.append(f"{h_sql} BETWEEN :min_h AND :max_h")
        p.update(min_h=b.min_h, max_h=b.max_h)


def _in(name: str, values: frozenset[str], col: str, params: dict[str, Any]) -> str:
    keys = [f"{name}{i}" for i in range(len(values))]
    params.update(zip(keys, sorted(values), strict=True))
    return f"{col} IN ({', '.join(':' + k for k in keys)})" if keys else "FALSE"


def change_where(f: mh.ChangeFilter, d: Dialect) -> tuple[str, dict[str, Any]]:
    """A WHERE clause (over ``c`` and ``r``) and its parameters."""
    parts: list[str] = []
    p: dict[str, Any] = {}
    if f.box is not None:
        _in_box(f.box, d.change_box, d.change_h, parts, p)
    if f.time is not None and f.time.start_ns is not None:
        parts.append("r.applied_ns >= :t_start")
        p["t_start"] = f.time.start_ns
    if f.time is not None and f.time.end_ns is not None:
        parts.append("r.applied_ns <= :t_end")
        p["t_end"] = f.time.end_ns
    if f.classes is not None:
        parts.append(_in("cls", f.classes, "c.cls", p))
    if f.actions != frozenset(mh.ACTIONS):
        parts.append(_in("act", f.actions, "c.kind", p))
    if "keep" not in f.actions:  # in these words, so that SQLite takes the partial index
        parts.append("c." + NOT_KEEP)
    if f.session_id is not None:
        parts.append("r.session_id = :session_id")
        p["session_id"] = f.session_id
    if f.rev_min is not None:
        parts.append("c.revision >= :rev_min")
        p["rev_min"] = f.rev_min
    if f.rev_max is not None:
        parts.append("c.revision <= :rev_max")
        p["rev_max"] = f.rev_max
    if f.object_id is not None:
        parts.append("c.object_id = :object_id")
        p["object_id"] = f.object_id
    if f.review_states is not None:
        parts.append(_in("rs", f.review_states, "COALESCE(p.status, 'auto_applied')", p))
    return (" AND ".join(parts) or "TRUE"), p


def object_where(f: mh.ObjectFilter, d: Dialect) -> tuple[str, dict[str, Any]]:
    """A WHERE clause over ``map_objects`` and its parameters: the published map's objects
    (a rejected add is not one)."""
    parts: list[str] = [OBJECT_PUBLISHED]
    p: dict[str, Any] = {}
    if f.box is not None:
        _in_box(f.box, d.object_box, d.object_h, parts, p)
    if f.time is not None:
        parts.append("first_seen_ns IS NOT NULL AND last_seen_ns IS NOT NULL")
        if f.time.end_ns is not None:
            parts.append("first_seen_ns <= :t_end")
            p["t_end"] = f.time.end_ns
        if f.time.start_ns is not None:
            parts.append("last_seen_ns >= :t_start")
            p["t_start"] = f.time.start_ns
    if f.classes is not None:
        parts.append(_in("cls", f.classes, "cls", p))
    if f.status is not None:
        parts.append("status = :status")
        p["status"] = f.status
    return (" AND ".join(parts) or "TRUE"), p


def diff_where(rev_from: int, rev_to: int, box: mh.Box | None,
               d: Dialect) -> tuple[str, dict[str, Any]]:
    """Every change in ``(rev_from, rev_to]`` of the objects that some change in that range
    places inside ``box`` (before or after), so each object's run is complete."""
    p: dict[str, Any] = {"rev_from": rev_from, "rev_to": rev_to}
    where = "c.revision > :rev_from AND c.revision <= :rev_to"
    if box is not None:
        p.update(_box_params(box))
        where += (" AND c.object_id IN (SELECT c.object_id FROM map_changes c WHERE "
                  f"c.revision > :rev_from AND c.revision <= :rev_to AND "
                  f"(({d.change_box}) OR ({d.change_before_box})))")
    return where, p


# -- review (hdmap.mapping.review): both stores name the times *_ns in their SELECTs

def proposal_from(r: Any) -> Proposal:
    dec = r["decided_ns"]
    return Proposal(int(r["proposal_id"]), int(r["change_id"]), int(r["revision"]), r["kind"],
                    r["object_id"], r["status"], int(r["version"]), r["comment"],
                    int(r["created_ns"] or 0), None if dec is None else int(dec),
                    r["decided_by"])


def rejection_row(r: Any) -> Rejection:
    fb = r["feedback"]
    return rejection_from(r["object_id"], r["kind"], json.loads(fb) if isinstance(fb, str)
                          else dict(fb))


def decision_from(r: Any) -> Decision:
    return Decision(int(r["decision_id"]), int(r["proposal_id"]), r["action"],
                    r["from_status"], r["to_status"], r["comment"], r["reviewer"],
                    int(r["decided_ns"] or 0))


def proposal_rows(rev: int, records: list[mh.ChangeRecord]) -> list[dict[str, Any]]:
    """One proposal per add / delete / move of a revision, with the policy's status."""
    return [{"rev": rev, "object_id": r.object_id, "status": initial_status(r)}
            for r in records if r.action in mh.MAP_ACTIONS]


def proposal_states_where(states: frozenset[str] | None) -> tuple[str, dict[str, Any]]:
    p: dict[str, Any] = {}
    return ("TRUE" if states is None else _in("st", states, "status", p)), p


def change_order(f: mh.ChangeFilter) -> str:
    """ORDER BY for a page of changes. With a box the planner would walk the primary key in
    order and filter (thousands of rows for a page of 10 on a big map); ``+ 0`` makes it
    take the box's rows from the spatial index and sort those few instead."""
    return "c.change_id + 0" if f.box is not None else "c.change_id"


def object_order(f: mh.ObjectFilter) -> str:
    """ORDER BY for a page of objects (the same reason as :func:`change_order`)."""
    return "object_id || ''" if f.box is not None else "object_id"


def count_from(f: mh.ChangeFilter) -> str:
    """The FROM of a count of changes: the joins only where the filter needs them (a count
    of the whole history then reads one table)."""
    sql = "map_changes c"
    if f.time is not None or f.session_id is not None:
        sql += " JOIN map_revisions r ON r.revision = c.revision"
    if f.review_states is not None:
        sql += " LEFT JOIN change_proposals p ON p.change_id = c.change_id"
    return sql
