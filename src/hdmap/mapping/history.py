"""Plain data of the map's history and the pure functions over it (no storage here).

Every applied session makes one *revision*; a revision records one *change* per map object it
touched, with the object's position before and after (``None`` where the object was not an
active part of the map) and the evidence behind it. Actions:

* ``add``: not active before, active after;
* ``delete``: active before, not after (deleted by misses, or gone when re-derived);
* ``move``: active before and after, the horizontal position changed by more than
  :data:`MOVE_M`;
* ``keep``: the session saw the object, which stayed where it was;
* ``update``: other bookkeeping changed (support, misses, a small shift).

``add``, ``delete`` and ``move`` are what the map's users see (:data:`MAP_ACTIONS`); ``keep``
and ``update`` make an object's full history. Positions are ``llh`` (lat deg, lon deg,
ellipsoidal height m); times Unix ns UTC.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from hdmap.mapping.types import MapObject

Llh = tuple[float, float, float]
Action = Literal["add", "delete", "move", "keep", "update"]
ACTIONS: tuple[Action, ...] = ("add", "delete", "move", "keep", "update")
MAP_ACTIONS: frozenset[str] = frozenset({"add", "delete", "move"})
MOVE_M = 1.0  # a change of horizontal position above this (m) is a move
_M_PER_DEG = 111_320.0  # metres per degree of latitude (mean); enough to compare with MOVE_M


@dataclass(frozen=True, slots=True)
class Evidence:
    """What stands behind a change: the sessions that saw the object, its support and misses,
    first and last seen (ns), and a confidence in the change (0-1, see :func:`confidence`)."""

    sessions: tuple[str, ...] = ()
    support: int = 0
    misses: int = 0
    first_seen_ns: int | None = None
    last_seen_ns: int | None = None
    confidence: float = 0.5


@dataclass(frozen=True, slots=True)
class ChangeRecord:
    """One object's change in one revision, as the apply step computes it. ``position``:
    where the change is (the object's position after, or before where it is gone)."""

    object_id: str
    cls: str
    action: Action
    position: Llh
    before: Llh | None
    after: Llh | None
    evidence: Evidence


@dataclass(frozen=True, slots=True)
class Change:
    """A stored change: its record plus where it sits in the history. ``review_state`` is
    ``auto_applied`` unless a reviewer's proposal says otherwise."""

    change_id: int
    revision: int
    session_id: str
    applied_ns: int
    record: ChangeRecord
    review_state: str = "auto_applied"
    proposal_id: int | None = None


@dataclass(frozen=True, slots=True)
class RevisionInfo:
    """One applied session: its id, recording time, when it was applied, and counts."""

    revision: int
    session_id: str
    t_ns: int
    applied_ns: int
    n_adds: int
    n_deletes: int
    n_moves: int
    n_keeps: int


@dataclass(frozen=True, slots=True)
class StoredObject:
    """A current map object with what the store keeps beside it."""

    obj: MapObject
    source: Literal["survey", "phone"]
    revision: int
    review_state: str | None = None  # its proposal that counts: pending, accepted, rejected
    attributes: dict[str, Any] = field(default_factory=dict)  # as imported (surveyed objects)
    review_action: str | None = None  # that proposal's kind (add, delete, move)


@dataclass(frozen=True, slots=True)
class Box:
    """A query box (degrees WGS84), heights optional (m, ellipsoidal)."""

    min_lat: float
    min_lon: float
    max_lat: float
    max_lon: float
    min_h: float | None = None
    max_h: float | None = None

    def contains(self, llh: Llh) -> bool:
        inside = (self.min_lat <= llh[0] <= self.max_lat
                  and self.min_lon <= llh[1] <= self.max_lon)
        if self.min_h is not None and self.max_h is not None:
            inside = inside and self.min_h <= llh[2] <= self.max_h
        return inside


@dataclass(frozen=True, slots=True)
class TimeRange:
    """A closed time interval in Unix ns; ``None`` is an open end."""

    start_ns: int | None = None
    end_ns: int | None = None

    def contains(self, t_ns: int) -> bool:
        return ((self.start_ns is None or t_ns >= self.start_ns)
                and (self.end_ns is None or t_ns <= self.end_ns))

    def overlaps(self, first_ns: int | None, last_ns: int | None) -> bool:
        """Whether ``[first_ns, last_ns]`` meets the range (an extent without times never)."""
        if first_ns is None or last_ns is None:
            return False
        return ((self.end_ns is None or first_ns <= self.end_ns)
                and (self.start_ns is None or last_ns >= self.start_ns))


@dataclass(frozen=True, slots=True)
class ChangeFilter:
    """Which changes to read. ``revisions`` is an inclusive range (either end open)."""

    box: Box | None = None
    time: TimeRange | None = None
    classes: frozenset[str] | None = None
    actions: frozenset[str] = MAP_ACTIONS
    session_id: str | None = None
    rev_min: int | None = None
    rev_max: int | None = None
    object_id: str | None = None
    review_states: frozenset[str] | None = None

    def matches(self, c: Change) -> bool:
        r = c.record
        return ((self.box is None or self.box.contains(r.position))
                and (self.time is None or self.time.contains(c.applied_ns))
                and (self.classes is None or r.cls in self.classes)
                and r.action in self.actions
                and (self.session_id is None or c.session_id == self.session_id)
                and (self.rev_min is None or c.revision >= self.rev_min)
                and (self.rev_max is None or c.revision <= self.rev_max)
                and (self.object_id is None or r.object_id == self.object_id)
                and (self.review_states is None or c.review_state in self.review_states))


@dataclass(frozen=True, slots=True)
class ObjectFilter:
    """Which current map objects to read. ``time`` keeps objects whose first-to-last-seen
    extent meets it (objects never seen have no extent and are left out)."""

    box: Box | None = None
    time: TimeRange | None = None
    classes: frozenset[str] | None = None
    status: str | None = None

    def matches(self, o: MapObject) -> bool:
        return ((self.box is None or self.box.contains(o.llh))
                and (self.time is None or self.time.overlaps(o.first_seen_ns, o.last_seen_ns))
                and (self.classes is None or o.cls in self.classes)
                and (self.status is None or o.status == self.status))


@dataclass(frozen=True, slots=True)
class DiffEntry:
    """One object's net change between two revisions, in the manner of an OSM augmented diff:
    ``create`` (old is None), ``delete`` (new is None) or ``modify`` (moved); ``revision`` is
    the last revision in the range that touched it, ``evidence`` the latest."""

    object_id: str
    cls: str
    action: Literal["create", "modify", "delete"]
    old: Llh | None
    new: Llh | None
    revision: int
    session_id: str
    evidence: Evidence


def horizontal_m(a: Llh, b: Llh) -> float:
    """East-north distance between two nearby positions (equirectangular; metres)."""
    dn = (a[0] - b[0]) * _M_PER_DEG
    de = (a[1] - b[1]) * _M_PER_DEG * math.cos(math.radians((a[0] + b[0]) / 2))
    return math.hypot(dn, de)


def confidence(action: str, support: int, misses: int) -> float:
    """Confidence in a change from the object's support and misses: Laplace's rule of
    succession gives the chance the object is there, (support + 1) / (support + misses + 2);
    a delete's confidence is the chance it is gone."""
    p_there = (support + 1) / (support + misses + 2)
    return round(1.0 - p_there if action == "delete" else p_there, 4)


def _active(o: MapObject | None) -> Llh | None:
    return o.llh if o is not None and o.status == "active" else None


def evidence_of(o: MapObject, action: str) -> Evidence:
    return Evidence(tuple(sorted(o.seen_by)), o.support, o.misses, o.first_seen_ns,
                    o.last_seen_ns, confidence(action, o.support, o.misses))


def classify(before: MapObject | None, after: MapObject | None, session_id: str,
             move_m: float = MOVE_M) -> ChangeRecord | None:
    """The change from ``before`` to ``after`` (the same object; either may be absent), or
    ``None`` when nothing about it changed and the session did not see it."""
    if before is None and after is None:
        return None
    b, a = _active(before), _active(after)
    o = after if after is not None else before
    assert o is not None
    action: Action
    if b is None and a is not None:
        action = "add"
    elif b is not None and a is None:
        action = "delete"
    elif b is not None and a is not None and horizontal_m(b, a) > move_m:
        action = "move"
    elif after is not None and session_id in after.seen_by:
        action = "keep"
    elif before != after:
        action = "update"
    else:
        return None
    if b is None and a is None:  # deleted before and after: bookkeeping only
        action = "update"
    ev_from = after if after is not None else before
    assert ev_from is not None
    return ChangeRecord(o.object_id, o.cls, action, o.llh, b, a, evidence_of(ev_from, action))


def changes_between(before: Iterable[MapObject], after: Iterable[MapObject],
                    session_id: str, move_m: float = MOVE_M) -> list[ChangeRecord]:
    """Every object's change when the map goes from ``before`` to ``after`` (sorted by id).
    A surveyed object is never absent; a phone-made one that is absent after is gone."""
    b = {o.object_id: o for o in before}
    a = {o.object_id: o for o in after}
    out = []
    for k in sorted(b.keys() | a.keys()):
        rec = classify(b.get(k), a.get(k), session_id, move_m)
        if rec is not None:
            out.append(rec)
    return out


def net_diff(changes: Sequence[Change], box: Box | None = None,
             move_m: float = MOVE_M) -> list[DiffEntry]:
    """The net change per object over a run of changes (every change of each object between
    two revisions, any order): old = the first change's ``before``, new = the last's
    ``after``. Objects that end where they started, or that came and went, are left out;
    with ``box``, only objects whose old or new position is inside it."""
    by_obj: dict[str, list[Change]] = {}
    for c in changes:
        by_obj.setdefault(c.record.object_id, []).append(c)
    out = []
    for oid in sorted(by_obj):
        run = sorted(by_obj[oid], key=lambda c: (c.revision, c.change_id))
        old, new, last = run[0].record.before, run[-1].record.after, run[-1]
        action: Literal["create", "modify", "delete"]
        if old is None and new is not None:
            action = "create"
        elif old is not None and new is None:
            action = "delete"
        elif old is not None and new is not None and horizontal_m(old, new) > move_m:
            action = "modify"
        else:
            continue
        if box is not None and not ((old is not None and box.contains(old))
                                    or (new is not None and box.contains(new))):
            continue
        out.append(DiffEntry(oid, last.record.cls, action, old, new, last.revision,
                             last.session_id, last.record.evidence))
    return out
