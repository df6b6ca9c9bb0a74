"""How every map store applies a session: one algorithm, each store supplying storage.

Inside the store's transaction (and lock): if the session is known, nothing changes.
Otherwise its evidence is saved; the *closure* of its region (grown until no stored evidence
outside it touches it) is re-derived by :func:`hdmap.mapping.replay` from the surveyed
objects and all evidence touching it, in recording-time order; the derived objects and
candidates replace what the closure held, and one revision with its changes is recorded
(each object's action, position before and after, and evidence). The re-derivation takes the
reviewers' standing rejections in (:mod:`hdmap.mapping.feedback`), so a rejected delete is
not proposed again from the same misses and a rejected add not from the same sessions.
So the map is a function of the set of sessions applied and of the rejections, whatever
their order.
"""

from __future__ import annotations

import time
from typing import Protocol

from hdmap.errors import InternalError
from hdmap.mapping.derive import replay
from hdmap.mapping.feedback import Feedback, Rejection
from hdmap.mapping.history import ChangeRecord, changes_between
from hdmap.mapping.session_check import SessionCheck
from hdmap.mapping.types import Candidate, MapDiff, MapObject, Params, SessionEvidence
from hdmap.ports import Region

MAX_CLOSURE_STEPS = 50


class EvidenceTx(Protocol):
    """What a store provides inside one transaction."""

    def has_session(self, session_id: str) -> bool: ...

    def save_evidence(self, evidence: SessionEvidence, region: Region) -> None: ...

    def evidence_touching(self, region: Region) -> list[tuple[SessionEvidence, Region]]: ...

    def survey_objects(self, region: Region) -> list[MapObject]: ...

    def current_objects(self, region: Region) -> list[MapObject]: ...

    def rejections(self) -> list[Rejection]: ...

    def write_state(self, region: Region, objects: list[MapObject],
                    candidates: list[Candidate], revision: Revision) -> None: ...


class Revision:
    """One applied session's record: when, and one change per object it touched (with the
    positions before and after and the evidence; :mod:`hdmap.mapping.history`)."""

    def __init__(self, session_id: str, t_ns: int, applied_ns: int,
                 records: list[ChangeRecord], n_keeps: int) -> None:
        self.session_id, self.t_ns, self.applied_ns = session_id, t_ns, applied_ns
        self.records, self.n_keeps = records, n_keeps

    def count(self, action: str) -> int:
        return sum(1 for r in self.records if r.action == action)


class DryRun(Exception):  # noqa: N818 -- control flow, not an error: carries the diff
    """Raised inside a store's transaction to roll it back with the diff it would make."""

    def __init__(self, diff: MapDiff) -> None:
        self.diff = diff
        super().__init__("dry run")


def closure(tx: EvidenceTx, region: Region) -> tuple[Region, list[SessionEvidence]]:
    area = region
    for _ in range(MAX_CLOSURE_STEPS):
        found = tx.evidence_touching(area)
        grown = area
        for _, r in found:
            grown = grown.union(r)
        if grown == area:
            return area, [e for e, _ in found]
        area = grown
    raise InternalError("map.closure_unsettled", "the evidence closure did not settle "
                        f"after {MAX_CLOSURE_STEPS} steps; the map is one huge area")


def apply_evidence(tx: EvidenceTx, evidence: SessionEvidence, region: Region,
                   params: Params) -> MapDiff:
    sid = evidence.session_id
    if tx.has_session(sid):
        return MapDiff(objects=tx.current_objects(region), applied=False)
    if params.apply_mode == "incremental":
        from hdmap.store.incremental import IncrementalTx, apply_incremental

        if not isinstance(tx, IncrementalTx):
            raise InternalError("map.no_incremental", "this store cannot apply "
                                "incrementally; set HDMAP_APPLY_MODE=replay")
        return apply_incremental(tx, evidence, region, params)
    tx.save_evidence(evidence, region)
    area, evidences = closure(tx, region)
    derived = replay(tx.survey_objects(area), evidences, params,
                     feedback=Feedback.of(tx.rejections()))
    diff, revision = outcome(tx.current_objects(area), derived.objects, derived.candidates,
                             sid, evidence.t_ns, derived.checks)
    tx.write_state(area, derived.objects, derived.candidates, revision)
    return diff


def outcome(before_objects: list[MapObject], objects: list[MapObject],
            candidates: list[Candidate], sid: str, t_ns: int,
            checks: dict[str, SessionCheck]) -> tuple[MapDiff, Revision]:
    """What applying session ``sid`` changed, from the objects before and after: the diff
    it answers and the revision it records."""
    before = {o.object_id: o for o in before_objects}
    after = {o.object_id: o for o in objects}
    adds = sorted(k for k, o in after.items() if o.status == "active" and (
        k not in before or before[k].status != "active"))
    deletes = sorted(k for k, o in after.items() if o.status == "deleted" and k in before
                     and before[k].status == "active")
    gone = sorted(k for k in before if k not in after and before[k].status == "active")
    keeps = sorted(k for k, o in after.items() if sid in o.seen_by)
    records = changes_between(before.values(), objects, sid)
    applied_ns = time.time_ns() // 1000 * 1000  # microseconds: what PostgreSQL keeps
    return (MapDiff(adds=[after[k] for k in adds], deletes=deletes + gone, keeps=keeps,
                    objects=objects, candidates=candidates,
                    counters={o.object_id: o.misses for o in objects}, applied=True,
                    checks=checks),
            Revision(sid, t_ns, applied_ns, records, len(keeps)))


def survey_state(o: MapObject) -> MapObject:
    """A surveyed object as imported: active, no support, no misses, no sessions."""
    return MapObject(o.object_id, o.cls, o.llh)
