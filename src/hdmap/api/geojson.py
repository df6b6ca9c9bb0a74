"""GeoJSON of our records, as ``docs/api.md`` documents it (and the viewer reads): the map's
objects, its changes and the processed sessions, one Feature each. The features, diffs and
review routes answer with these."""

from __future__ import annotations

from typing import Any

from hdmap.api import ogc
from hdmap.mapping import review
from hdmap.mapping.history import Change, StoredObject
from hdmap.service.job import quarantine_of


def published_status(s: StoredObject) -> str | None:
    """The map as reviewed (:func:`hdmap.mapping.review.published_status`, the state
    machine of docs/api.md "Review"): an engine delete waits for its reviewer, a rejected
    delete is ``active`` again, a rejected add is not on the map (``None``; the stores
    leave it out)."""
    return review.published_status(s.obj.status, s.review_state, s.review_action)


def object_feature(s: StoredObject) -> dict[str, Any]:
    o = s.obj
    return {"type": "Feature", "id": o.object_id, "geometry": ogc.point(o.llh),
            "properties": {
                "class": o.cls, "status": published_status(s), "engine_status": o.status,
                "source": s.source,
                "attributes": s.attributes,
                "first_seen": ogc.rfc3339(o.first_seen_ns),
                "last_seen": ogc.rfc3339(o.last_seen_ns), "support": o.support,
                "misses": o.misses, "revision": s.revision, "seen_by": sorted(o.seen_by),
                "missed_by": sorted(o.missed_by), "review_state": s.review_state,
                "review_action": s.review_action}}


def change_feature(c: Change) -> dict[str, Any]:
    r, e = c.record, c.record.evidence
    return {"type": "Feature", "id": str(c.change_id), "geometry": ogc.point(r.position),
            "properties": {
                "action": r.action, "object_id": r.object_id, "class": r.cls,
                "before": ogc.position(r.before), "after": ogc.position(r.after),
                "evidence": {"sessions": list(e.sessions), "support": e.support,
                             "misses": e.misses, "first_seen": ogc.rfc3339(e.first_seen_ns),
                             "last_seen": ogc.rfc3339(e.last_seen_ns),
                             "confidence": e.confidence},
                "revision": c.revision, "session_id": c.session_id,
                "review_state": c.review_state, "proposal_id": c.proposal_id,
                "in_effect": review.in_effect(r.action, c.review_state),
                "time": ogc.rfc3339(c.applied_ns)}}


def session_feature(row: Any) -> dict[str, Any]:
    track = row["trajectory"] or []
    geom = ({"type": "LineString", "coordinates": [[p[0], p[1], p[2]] for p in track]}
            if len(track) >= 2 else None)
    return {"type": "Feature", "id": row["session_id"], "geometry": geom,
            "properties": {"device_id": row["device_id"], "start": ogc.rfc3339(row["t_start_ns"]),
                           "end": ogc.rfc3339(row["t_end_ns"]), "job_id": row["job_id"],
                           "job_state": row["job_state"],
                           "quarantine": quarantine_of(row["job_result"])}}
