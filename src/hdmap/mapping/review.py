"""Review of map changes, in the manner of OSMCha: each add, delete and move becomes a
*proposal*; the auto-apply policy settles some at once (an add seen by enough distinct
sessions), the rest wait for a reviewer, who accepts or rejects (with a comment) or reopens a
settled one. Every decision is recorded; a proposal's ``version`` grows with each, and a
decision must name the version it saw (``If-Match``), so of two reviewers who saw the same
version one wins and the other is told it is stale. Plain data and the pure rules here; the
stores keep them (:class:`hdmap.ports.MapReview`).

The map itself is the engine's: a decision does not change the derived map (yet); a rejected
change is flagged (``review_state``) for the map's consumers.
"""

from __future__ import annotations

from dataclasses import dataclass

from hdmap.errors import RequestError
from hdmap.mapping.history import ChangeRecord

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
    """The state ``action`` leads ``p`` to, or a refusal: ``412 review.stale`` when the
    reviewer saw another version, ``409 review.bad_transition`` when the action does not
    apply to the state, ``400 review.bad_action`` for an unknown action."""
    if action not in TRANSITIONS:
        raise RequestError(400, "review.bad_action", f"action {action!r}: one of "
                           f"{', '.join(TRANSITIONS)}")
    if if_version != p.version:
        raise RequestError(412, "review.stale", f"proposal {p.proposal_id} is at version "
                           f"{p.version}, not {if_version}: someone decided since; fetch it "
                           "again", current_version=p.version, status_now=p.status)
    starts, to = TRANSITIONS[action]
    if p.status not in starts:
        raise RequestError(409, "review.bad_transition", f"cannot {action} a proposal that is "
                           f"{p.status} (only one that is {' or '.join(sorted(starts))})")
    return to


def stale(p: Proposal, if_version: int) -> RequestError:
    return RequestError(412, "review.stale", f"proposal {p.proposal_id} changed while it was "
                        f"decided (version {if_version} is stale); fetch it again",
                        current_version=p.version, status_now=p.status)


def not_found(proposal_id: int) -> RequestError:
    return RequestError(404, "review.not_found", f"no proposal {proposal_id}")
