"""An in-memory :class:`hdmap.ports.MapStore` (tests, benchmarks, the demo until a database
is configured). Same contract as the database stores: atomic, idempotent per session, and
the same history (:class:`hdmap.ports.MapHistory`)."""

from __future__ import annotations

import copy
import dataclasses
import threading
import time
from collections.abc import Iterable
from typing import Any

from hdmap.mapping.feedback import Rejection
from hdmap.mapping.history import (
    ACTIONS,
    MAP_ACTIONS,
    Box,
    Change,
    ChangeFilter,
    ChangeRecord,
    DiffEntry,
    ObjectFilter,
    RevisionInfo,
    StoredObject,
    net_diff,
)
from hdmap.mapping.review import (
    POLICY,
    Decision,
    Proposal,
    engine_status_after,
    initial_status,
    next_status,
    not_found,
    object_review,
    policy_comment,
    published_changes,
    published_status,
    rejection,
)
from hdmap.mapping.types import Candidate, MapDiff, MapObject, Params, SessionEvidence
from hdmap.ports import Region
from hdmap.store.apply import Revision, apply_evidence, survey_state


class MemoryMapStore:
    def __init__(self, survey: Iterable[MapObject] = ()) -> None:
        self._survey: dict[str, MapObject] = {o.object_id: survey_state(o) for o in survey}
        self._objects: dict[str, MapObject] = dict(self._survey)
        self._candidates: dict[str, Candidate] = {}
        self._evidence: dict[str, tuple[SessionEvidence, Region]] = {}
        self._revisions: list[RevisionInfo] = []
        self._changes: list[Change] = []
        self._object_rev: dict[str, int] = {}
        self._attributes: dict[str, dict[str, Any]] = {}
        self._proposals: dict[int, Proposal] = {}  # by proposal id
        self._proposal_of: dict[int, int] = {}  # change id -> proposal id
        self._decisions: list[Decision] = []
        self._feedback: dict[int, Rejection] = {}  # proposal id -> its rejection, while rejected
        self._lock = threading.RLock()

    def import_objects(self, objects: Iterable[MapObject],
                       attributes: Iterable[dict[str, Any]] | None = None) -> int:
        new = [survey_state(o) for o in objects]
        attrs = list(attributes) if attributes is not None else [{} for _ in new]
        with self._lock:
            ids = [o.object_id for o in new]
            dup = (set(ids) & set(self._objects)) or (len(set(ids)) < len(ids))
            if dup:
                raise ValueError("duplicate object id: an object is already in the map")
            for o, a in zip(new, attrs, strict=True):
                self._survey[o.object_id] = self._objects[o.object_id] = o
                self._attributes[o.object_id] = dict(a)
            return len(new)

    def count(self) -> int:
        with self._lock:
            return len(self._objects)

    # -- queries
    def objects_in(self, region: Region) -> list[MapObject]:
        with self._lock:
            return sorted((o for o in self._objects.values() if region.contains(o.llh)),
                          key=lambda o: o.object_id)

    def survey_objects_in(self, region: Region) -> list[MapObject]:
        with self._lock:
            return self.survey_objects(region)

    def candidates_in(self, region: Region) -> list[Candidate]:
        with self._lock:
            return sorted((c for c in self._candidates.values()
                           if region.contains(c.observation.llh)),
                          key=lambda c: c.observation.obs_id)

    def all_objects(self) -> list[MapObject]:
        with self._lock:
            return sorted(self._objects.values(), key=lambda o: o.object_id)

    def applied_sessions(self) -> list[str]:
        with self._lock:
            return sorted(self._evidence)

    def apply(self, evidence: SessionEvidence, region: Region, params: Params,
              dry_run: bool = False) -> MapDiff:
        with self._lock:
            if not dry_run:
                return apply_evidence(self, evidence, region, params)
            saved = copy.copy(self.__dict__)
            saved = {k: copy.copy(v) if k != "_lock" else v for k, v in saved.items()}
            try:
                return apply_evidence(self, evidence, region, params)
            finally:
                self.__dict__.update(saved)  # what would change, nothing changed

    # -- EvidenceTx (called under the lock)
    def rejections(self) -> list[Rejection]:
        return [r for pid, r in sorted(self._feedback.items())
                if self._proposals[pid].status == "rejected"]

    def has_session(self, session_id: str) -> bool:
        return session_id in self._evidence

    def save_evidence(self, evidence: SessionEvidence, region: Region) -> None:
        self._evidence[evidence.session_id] = (evidence, region)

    def evidence_touching(self, region: Region) -> list[tuple[SessionEvidence, Region]]:
        return [(e, r) for e, r in self._evidence.values() if r.intersects(region)]

    def survey_objects(self, region: Region) -> list[MapObject]:
        return sorted((o for o in self._survey.values() if region.contains(o.llh)),
                      key=lambda o: o.object_id)

    def current_objects(self, region: Region) -> list[MapObject]:
        return [o for o in self._objects.values() if region.contains(o.llh)]

    def write_state(self, region: Region, objects: list[MapObject],
                    candidates: list[Candidate], revision: Revision) -> None:
        for k in [k for k, o in self._objects.items()
                  if region.contains(o.llh) and k not in self._survey]:
            del self._objects[k]
        for k in [k for k, c in self._candidates.items() if region.contains(c.observation.llh)]:
            del self._candidates[k]
        for o in objects:
            self._objects[o.object_id] = o
        for c in candidates:
            self._candidates[c.observation.obs_id] = c
        rev = len(self._revisions) + 1
        self._revisions.append(RevisionInfo(
            rev, revision.session_id, revision.t_ns, revision.applied_ns, revision.count("add"),
            revision.count("delete"), revision.count("move"), revision.n_keeps))
        first = len(self._changes) + 1
        for i, r in enumerate(revision.records):
            self._changes.append(Change(first + i, rev, revision.session_id,
                                        revision.applied_ns, r))
            self._object_rev[r.object_id] = rev
            if r.action in MAP_ACTIONS:
                self._propose(first + i, rev, r, revision.applied_ns)

    def _propose(self, change_id: int, rev: int, r: ChangeRecord, now: int) -> None:
        status = initial_status(r)
        pid = len(self._proposals) + 1
        auto = status == "auto_applied"
        self._proposals[pid] = Proposal(pid, change_id, rev, r.action, r.object_id, status, 1,
                                        None, now, now if auto else None,
                                        POLICY if auto else None)
        self._proposal_of[change_id] = pid
        if auto:
            self._decisions.append(Decision(len(self._decisions) + 1, pid, "auto_apply", None,
                                            status, policy_comment(), POLICY, now))

    def _view(self, c: Change) -> Change:
        pid = self._proposal_of.get(c.change_id)
        if pid is None:
            return c
        return dataclasses.replace(c, review_state=self._proposals[pid].status, proposal_id=pid)

    # -- MapReview
    def proposals(self, states: frozenset[str] | None = None, limit: int | None = None,
                  offset: int = 0) -> tuple[list[Proposal], int]:
        with self._lock:
            found = [p for _, p in sorted(self._proposals.items())
                     if states is None or p.status in states]
        return found[offset:None if limit is None else offset + limit], len(found)

    def proposal(self, proposal_id: int) -> Proposal | None:
        with self._lock:
            return self._proposals.get(proposal_id)

    def decisions(self, proposal_id: int) -> list[Decision]:
        with self._lock:
            return [d for d in self._decisions if d.proposal_id == proposal_id]

    def decide(self, proposal_id: int, action: str, reviewer: str, comment: str,
               if_version: int) -> Proposal:
        with self._lock:
            p = self._proposals.get(proposal_id)
            if p is None:
                raise not_found(proposal_id)
            to = next_status(p, action, if_version)
            now = time.time_ns()
            new = dataclasses.replace(p, status=to, version=p.version + 1, comment=comment,
                                      decided_ns=now, decided_by=reviewer)
            self._proposals[proposal_id] = new
            obj = self._objects.get(p.object_id)
            rej = rejection(p.kind, to, obj, () if obj is None else (
                sid for sid, (_, where) in self._evidence.items() if where.contains(obj.llh)))
            if rej is not None:
                self._feedback[proposal_id] = rej
            else:
                self._feedback.pop(proposal_id, None)
            status = engine_status_after(p.kind, p.status, to)
            if status is not None and obj is not None:
                self._objects[p.object_id] = dataclasses.replace(
                    obj, status="active" if status == "active" else "deleted")
            self._decisions.append(Decision(len(self._decisions) + 1, proposal_id, action,
                                            p.status, to, comment, reviewer, now))
            return new

    # -- MapHistory
    def revisions(self) -> list[RevisionInfo]:
        with self._lock:
            return list(self._revisions)

    def revision_at(self, t_ns: int) -> int:
        with self._lock:
            return max((r.revision for r in self._revisions if r.applied_ns <= t_ns), default=0)

    def changes(self, where: ChangeFilter, limit: int | None = None,
                offset: int = 0) -> tuple[list[Change], int]:
        with self._lock:
            found = [v for v in map(self._view, self._changes) if where.matches(v)]
        return found[offset:None if limit is None else offset + limit], len(found)

    def change(self, change_id: int) -> Change | None:
        with self._lock:
            ok = 1 <= change_id <= len(self._changes)
            return self._view(self._changes[change_id - 1]) if ok else None

    def object_history(self, object_id: str) -> list[Change]:
        return self.changes(ChangeFilter(actions=frozenset(ACTIONS), object_id=object_id))[0]

    def diff(self, rev_from: int, rev_to: int, box: Box | None = None) -> list[DiffEntry]:
        with self._lock:
            run = [self._view(c) for c in self._changes if rev_from < c.revision <= rev_to]
        return net_diff(published_changes(run), box)

    def objects(self, where: ObjectFilter, limit: int | None = None,
                offset: int = 0) -> tuple[list[StoredObject], int]:
        with self._lock:
            review = self._review()
            found = [s for s in (self._stored(o, review) for o in sorted(
                self._objects.values(), key=lambda o: o.object_id) if where.matches(o))
                if _published(s)]
        return found[offset:None if limit is None else offset + limit], len(found)

    def object(self, object_id: str) -> StoredObject | None:
        with self._lock:
            o = self._objects.get(object_id)
            s = None if o is None else self._stored(o, self._review())
            return s if s is not None and _published(s) else None

    def _stored(self, o: MapObject, review: dict[str, Proposal]) -> StoredObject:
        p = review.get(o.object_id)
        return StoredObject(o, "survey" if o.object_id in self._survey else "phone",
                            self._object_rev.get(o.object_id, 0),
                            None if p is None else object_review(p.status),
                            dict(self._attributes.get(o.object_id, {})),
                            None if p is None else p.kind)

    def _review(self) -> dict[str, Proposal]:
        """Each object's proposal that counts: a pending one, else the latest."""
        out: dict[str, Proposal] = {}
        for p in sorted(self._proposals.values(),
                        key=lambda p: (p.status == "pending", p.proposal_id)):
            out[p.object_id] = p
        return out


def _published(s: StoredObject) -> bool:
    return published_status(s.obj.status, s.review_state, s.review_action) is not None
