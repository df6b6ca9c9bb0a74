"""A small map in the GeoJSON the API serves: objects, changes and sessions near Calgary."""

from __future__ import annotations

from typing import Any

LON0, LAT0 = -114.0719, 51.0447
DLAT_PER_M = 1.0 / 111_200.0
DLON_PER_M = 1.0 / 70_000.0


def _at(east_m: float, north_m: float, h: float = 1045.0) -> list[float]:
    return [LON0 + east_m * DLON_PER_M, LAT0 + north_m * DLAT_PER_M, h]


def _obj(oid: str, cls: str, east_m: float, north_m: float, **p: Any) -> dict[str, Any]:
    props: dict[str, Any] = {"class": cls, "status": "active", "source": "survey",
                             "first_seen": None, "last_seen": None, "support": 0, "misses": 0,
                             "revision": 1, "seen_by": [], "missed_by": [], "review_state": None}
    props.update(p)
    return {"type": "Feature", "id": oid, "geometry": {"type": "Point",
                                                      "coordinates": _at(east_m, north_m)},
            "properties": props}


def objects_fc() -> dict[str, Any]:
    obs = [_at(40.3, 10.2), _at(39.6, 9.7), _at(40.1, 10.4)]
    return {"type": "FeatureCollection", "features": [
        # seen again by both sessions, no change: "kept"
        _obj("obj-1", "hydrant", 0, 8, support=6, misses=0, first_seen="2026-05-01T10:00:00Z",
             last_seen="2026-05-02T10:00:05Z", seen_by=["s1", "s2"], revision=2),
        _obj("obj-2", "hydrant", 20, -8),  # never seen (off the drives' view): plain object
        _obj("obj-3", "post", 40, 10, source="phone", support=3, misses=1,
             first_seen="2026-05-01T10:00:20Z", last_seen="2026-05-01T10:00:21Z",
             seen_by=["s1"], missed_by=["s2"], revision=2, review_state="pending",
             detections=obs, frames=[_at(38, 0), _at(39, 0)]),  # added by s1
        _obj("obj-4", "post", 60, -8, status="deleted", support=0, misses=2,
             first_seen="2026-04-01T09:00:00Z", last_seen="2026-04-01T09:00:00Z",
             missed_by=["s1", "s2"], revision=3),  # deleted by s2
        _obj("obj-5", "bus_stop_sign", 80, 9, support=4, misses=0, seen_by=["s2"],
             first_seen="2026-05-02T10:00:09Z", last_seen="2026-05-02T10:00:10Z",
             revision=3),  # moved by s2
        _obj("obj-6", "bus_stop_sign", 100, -9, support=2, seen_by=["s2"],
             first_seen="2026-05-02T10:00:11Z", last_seen="2026-05-02T10:00:12Z",
             revision=3),  # kept
    ]}


def _change(cid: str, action: str, oid: str, cls: str, before: list[float] | None,
            after: list[float] | None, session: str, time: str, state: str,
            proposal: int | None, **ev: Any) -> dict[str, Any]:
    at = after or before
    assert at is not None

    def pos(c: list[float] | None) -> dict[str, float] | None:
        return None if c is None else {"lon": c[0], "lat": c[1], "h": c[2]}

    # two clocks: the evidence's first and last seen are the drive's (May), ``time`` is when
    # the server applied the revision (December); the viewer's time filter is drive time
    evidence = {"sessions": [session], "support": 3, "misses": 0, "first_seen": None,
                "last_seen": None, "confidence": 0.8}
    evidence.update(ev)
    return {"type": "Feature", "id": cid, "geometry": {"type": "Point", "coordinates": at},
            "properties": {"action": action, "object_id": oid, "class": cls,
                           "before": pos(before), "after": pos(after), "evidence": evidence,
                           "revision": 2 if session == "s1" else 3, "session_id": session,
                           "review_state": state, "proposal_id": proposal, "time": time}}


def changes_fc() -> dict[str, Any]:
    return {"type": "FeatureCollection", "features": [
        _change("1", "add", "obj-3", "post", None, _at(40, 10), "s1", "2026-12-12T10:05:00Z",
                "pending", 11, first_seen="2026-05-01T10:00:20Z",
                last_seen="2026-05-01T10:00:21Z"),
        # a delete has no sightings: its drive time is the session's that made it
        _change("2", "delete", "obj-4", "post", _at(60, -8), None, "s2", "2026-12-12T10:06:00Z",
                "auto_applied", None, support=0, misses=2, sessions=["s1", "s2"]),
        _change("3", "move", "obj-5", "bus_stop_sign", _at(78, 7), _at(80, 9), "s2",
                "2026-12-12T10:06:00Z", "accepted", 12, first_seen="2026-05-02T10:00:09Z",
                last_seen="2026-05-02T10:00:10Z"),
        _change("4", "add", "obj-7", "cone", None, _at(120, 2), "s2", "2026-12-12T10:06:00Z",
                "rejected", 13, first_seen="2026-05-02T10:00:15Z",
                last_seen="2026-05-02T10:00:15Z"),
    ]}


def sessions_fc() -> dict[str, Any]:
    def line(north_m: float) -> list[list[float]]:
        return [_at(e, north_m) for e in range(-10, 131, 10)]

    return {"type": "FeatureCollection", "features": [
        {"type": "Feature", "id": "s1", "geometry": {"type": "LineString",
                                                     "coordinates": line(0.0)},
         "properties": {"device_id": "phone-a", "start": "2026-05-01T10:00:00Z",
                        "end": "2026-05-01T10:00:30Z", "job_id": "j1", "job_state": "succeeded"}},
        {"type": "Feature", "id": "s2", "geometry": {"type": "LineString",
                                                     "coordinates": line(1.5)},
         "properties": {"device_id": "phone-b", "start": "2026-05-02T10:00:00Z",
                        "end": "2026-05-02T10:00:30Z", "job_id": "j2", "job_state": "succeeded"}},
    ]}
