"""Review of map changes, in the manner of OSMCha: each add, delete and move becomes a
*proposal*; the auto-apply policy settles some at once (an add seen by enough distinct
sessions), the rest wait for a reviewer, who accepts or rejects (with a comment) or reopens a
settled one. Every decision is recorded; a proposal's ``version`` grows with each, and a
decision must name the version it saw (``If-Match``), so of two reviewers who saw the same
version one wins and the other is told it is stale. Plain data and the pure rules here; the
stores keep them (:class:`hdmap.ports.MapReview`).

A decision makes the *published* map (the one state machine, ``docs/api.md`` "Review"):
a rejected delete puts the object back (``active``), a rejected add takes it out, an
accepted change stands as the engine made it (:func:`published_status`, :func:`in_effect`,
:func:`engine_status_after`). A rejection is also feedback for the engine
(:func:`rejection`, :mod:`hdmap.mapping.feedback`): the stores pass it to every later
re-derivation.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, replace

from hdmap.errors import ReviewError
from hdmap.mapping.feedback import Llh, Rejection
from hdmap.mapping.history import Change, ChangeRecord
from hdmap.mapping.types import MapObject

REVIEW_STATES: tuple[str, ...] = ("pending", "accepted", "rejected", "auto_applied")
AUTO_APPLY_MIN_SESSIONS = 3  # an add seen by at least this many distinct sessions applies
POLICY = "policy"  # the reviewer name of the auto-apply policy's decisions
# action -> (the states it may start from, the state it leads to)
TRANSITIONS: dict[str, tuple[frozenset[str], str]] = {
    "accept": (frozenset({"pending"}), "accepted"),
    "reject": (frozenset({"pending"}), "rejected"),
    "reopen": (frozenset({"accepted", "rejected", "auto_applied"}), "pending"),
}


@dataclass(frozen=True, slots=True)
class Proposal:
    proposal_id: int
    change_id: int
    revision: int
    kind: str
    object_id: str
    status: str
    version: int
    comment: str | None
    created_ns: int
    decided_ns: int | None
    decided_by: str | None = None  # the reviewer of the last decision (``policy``, a key id)


@dataclass(frozen=True, slots=True)
class Decision:
    decision_id: int
    proposal_id: int
    action: str
    from_status: str | None
    to_status: str
    comment: str
    reviewer: str
    decided_ns: int


def initial_status(r: ChangeRecord, min_sessions: int = AUTO_APPLY_MIN_SESSIONS) -> str:
    """The policy: an add with at least ``min_sessions`` distinct sessions applies at once;
    deletes, moves and thinner adds wait for a reviewer."""
    if r.action == "add" and len(set(r.evidence.sessions)) >= min_sessions:
        return "auto_applied"
    return "pending"


def policy_comment(min_sessions: int = AUTO_APPLY_MIN_SESSIONS) -> str:
    return f"auto-applied: an add seen by at least {min_sessions} distinct sessions"


def next_status(p: Proposal, action: str, if_version: int) -> str:
    """The state ``action`` leads ``p`` to, or a refusal (:class:`ReviewError`):
    ``review.stale`` when the reviewer saw another version, ``review.bad_transition`` when
    the action does not apply to the state, ``review.bad_action`` for an unknown action."""
    if action not in TRANSITIONS:
        raise ReviewError("review.bad_action", f"action {action!r}: one of "
                           f"{', '.join(TRANSITIONS)}")
    if if_version != p.version:
        raise ReviewError("review.stale", f"proposal {p.proposal_id} is at version "
                           f"{p.version}, not {if_version}: someone decided since; fetch it "
                           "again", current_version=p.version, status_now=p.status)
    starts, to = TRANSITIONS[action]
    if p.status not in starts:
        raise ReviewError("review.bad_transition", f"cannot {action} a proposal that is "
                           f"{p.status} (only one that is {' or '.join(sorted(starts))})")
    return to


def stale(p: Proposal, if_version: int) -> ReviewError:
    return ReviewError("review.stale", f"proposal {p.proposal_id} changed while it was "
                        f"decided (version {if_version} is stale); fetch it again",
                        current_version=p.version, status_now=p.status)


def not_found(proposal_id: int) -> ReviewError:
    return ReviewError("review.not_found", f"no proposal {proposal_id}")


# -- the published map: what each review state makes of a change and of its object

FEEDBACK_KINDS = frozenset({"add", "delete"})  # the kinds whose rejection the engine learns


def in_effect(action: str, state: str) -> bool:
    """Whether a change stands in the published map (``/diff`` leaves out those that do
    not): a rejected add or delete does not; every other change does (a rejected move is
    recorded, but the engine takes no feedback on moves: the map keeps its position)."""
    return not (state == "rejected" and action in FEEDBACK_KINDS)


def published_changes(changes: Iterable[Change]) -> list[Change]:
    """The changes as the published map saw them (what ``/diff`` nets): a rejected delete
    is left out and the object's later changes keep it where it was (the engine may still
    hold it deleted); a rejected add is left out with every later change of its object (it
    is not on the map) until a change in effect adds or deletes it again."""
    by_obj: dict[str, list[Change]] = {}
    for c in changes:
        by_obj.setdefault(c.record.object_id, []).append(c)
    out: list[Change] = []
    for run in by_obj.values():
        mode: str | None = None  # "back": a rejected delete; "off": a rejected add
        for c in sorted(run, key=lambda c: (c.revision, c.change_id)):
            r = c.record
            if r.action in FEEDBACK_KINDS:
                if not in_effect(r.action, c.review_state):
                    mode = "back" if r.action == "delete" else "off"
                    continue
                mode = None
            if mode == "off":
                continue
            if mode == "back":
                c = replace(c, record=replace(r, before=r.before or r.position,
                                              after=r.after or r.position))
            out.append(c)
    return out


def object_review(state: str | None) -> str | None:
    """An object's ``review_state`` from the state of its proposal that counts (a pending
    one, else the latest): ``pending``, ``accepted``, ``rejected``, or ``None`` (never put
    to a reviewer, or settled by the policy)."""
    return None if state in (None, "auto_applied") else state


def published_status(engine_status: str, state: str | None, action: str | None) -> str | None:
    """The object's status on the published map, from the engine's and the review of its
    proposal that counts (``state`` as :func:`object_review` gives it, ``action`` that
    proposal's kind): ``None`` where it is not on the map (a rejected add)."""
    if state == "rejected" and action == "add":
        return None
    if state == "rejected" and action == "delete":
        return "active"
    if state == "pending" and engine_status == "deleted":
        return "active"  # the engine's delete waits for its reviewer
    return engine_status


def engine_status_after(kind: str, from_status: str, to_status: str) -> str | None:
    """What a decision does to the stored (derived) object at once, before the next
    re-derivation takes the rejection in: rejecting a delete makes it ``active``, rejecting
    an add ``deleted``; reopening a rejection undoes that. ``None``: leave it."""
    if kind not in FEEDBACK_KINDS:
        return None
    if to_status == "rejected":
        return "active" if kind == "delete" else "deleted"
    if from_status == "rejected":
        return "deleted" if kind == "delete" else "active"
    return None


def rejection(kind: str, to_status: str, obj: MapObject | None,
              came_by: Iterable[str] = ()) -> Rejection | None:
    """The engine's feedback from a decision that leads a proposal of ``kind`` of ``obj``
    (as stored when decided) to ``to_status``; ``None`` for any decision but rejecting an
    add or a delete. A rejected add's sessions are those that saw it; a rejected delete's
    every session so far that did not see it: those whose misses it had, and those that
    came by (``came_by``: the sessions whose area holds it) once it was deleted -- under the
    count rules a deleted object collects no more misses, but those sessions are evidence
    the reviewer had too, not new misses."""
    if to_status != "rejected" or kind not in FEEDBACK_KINDS or obj is None:
        return None
    sessions = ((obj.missed_by | frozenset(came_by)) - obj.seen_by if kind == "delete"
                else obj.seen_by)
    return Rejection(obj.object_id, "delete" if kind == "delete" else "add", obj.cls, obj.llh,
                     frozenset(sessions))


def rejection_json(r: Rejection) -> dict[str, object]:
    return {"cls": r.cls, "llh": list(r.llh), "sessions": sorted(r.sessions)}


def rejection_from(object_id: str, kind: str, d: dict[str, object]) -> Rejection:
    llh = d["llh"]
    sessions = d["sessions"]
    assert isinstance(llh, list) and isinstance(sessions, list)
    at: Llh = (float(llh[0]), float(llh[1]), float(llh[2]))
    return Rejection(object_id, "delete" if kind == "delete" else "add", str(d["cls"]), at,
                     frozenset(str(s) for s in sessions))
