"""Review of map changes, in the manner of OSMCha: proposals listed by state (analyst or
admin), accepted / rejected / reopened with a comment (admin only). Each proposal has an
``ETag`` (its id and version); a decision must send it back in ``If-Match``, so of two
reviewers who saw the same version one wins and the other gets ``412 review.stale``.
Without ``If-Match``: ``428 review.if_match_required``."""

from __future__ import annotations

import re
from typing import Annotated, Any

from fastapi import APIRouter, Body, Header, Path, Query, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field

from hdmap.api import ogc
from hdmap.api.deps import Admin, Analyst, CtxDep, history_of
from hdmap.api.geojson import change_feature, published_status
from hdmap.errors import RequestError
from hdmap.mapping.review import REVIEW_STATES, TRANSITIONS, Decision, Proposal
from hdmap.ports import MapReview
from hdmap.service.context import AppContext

router = APIRouter(tags=["review"])
# a proposal id within the database's integers (a larger one overflows SQLite: a 500)
ETAG_PATTERN = r'^(W/)?"[0-9]{1,19}\.[0-9]{1,18}"$'
ETAG = re.compile(ETAG_PATTERN)
ProposalId = Annotated[int, Path(ge=0, le=ogc.DB_INT_MAX)]


class DecisionIn(BaseModel):
    comment: str = Field("", max_length=4000, description="why (kept with the decision)",
                         examples=["gone: checked on site"])


def review_of(ctx: AppContext) -> MapReview:
    store = ctx.map_store
    if not isinstance(store, MapReview):
        raise RequestError(501, "review.unsupported", "this map store keeps no review")
    return store


def etag(p: Proposal) -> str:
    return f'"{p.proposal_id}.{p.version}"'


def _version_of(if_match: str | None, proposal_id: int) -> int:
    if not if_match:
        raise RequestError(428, "review.if_match_required", "send the proposal's ETag in If-Match "
                           "(GET it first), so two reviewers cannot both win")
    if not ETAG.fullmatch(if_match.strip()):
        raise RequestError(400, "review.bad_if_match", f"If-Match {if_match[:40]!r} is not an ETag "
                           '(W/)"<id>.<version>": send the ETag the proposal came with')
    tag = if_match.strip().removeprefix("W/").strip('"')
    pid, _, version = tag.partition(".")
    if pid != str(proposal_id) or not (version.isascii() and version.isdigit()) or len(
            version) > 18:
        raise RequestError(412, "review.stale", f"If-Match {if_match!r} is not an ETag of "
                           f"proposal {proposal_id}; fetch it again")
    return int(version)


def _decision(d: Decision) -> dict[str, Any]:
    return {"decision_id": d.decision_id, "action": d.action, "from": d.from_status,
            "to": d.to_status, "comment": d.comment, "reviewer": d.reviewer,
            "time": ogc.rfc3339(d.decided_ns)}


def proposal_doc(ctx: AppContext, p: Proposal, with_decisions: bool = False) -> dict[str, Any]:
    change = history_of(ctx).change(p.change_id)
    doc: dict[str, Any] = {
        "proposal_id": p.proposal_id, "change_id": p.change_id, "revision": p.revision,
        "action": p.kind, "object_id": p.object_id, "state": p.status, "version": p.version,
        "etag": etag(p), "comment": p.comment, "created": ogc.rfc3339(p.created_ns),
        "decided": ogc.rfc3339(p.decided_ns), "decided_by": p.decided_by,
        "object_status": _object_status(ctx, p.object_id),
        "change": None if change is None else change_feature(change)}
    if with_decisions:
        doc["decisions"] = [_decision(d) for d in review_of(ctx).decisions(p.proposal_id)]
    return doc


def _object_status(ctx: AppContext, object_id: str) -> str | None:
    """The object's status on the published map now (``None``: not on it)."""
    s = history_of(ctx).object(object_id)
    return None if s is None else published_status(s)


_EXAMPLE = {"proposal_id": 2, "change_id": 41, "revision": 4, "action": "delete",
            "object_id": "post-03", "state": "pending", "version": 1, "etag": '"2.1"',
            "comment": None, "created": "2026-12-12T10:00:00Z", "decided": None,
            "decided_by": None, "object_status": "active",
            "change": {"type": "Feature", "id": "41", "geometry": None, "properties": {}}}


@router.get("/review/proposals", summary="Change proposals by state (oldest first)",
            responses={200: {"content": {"application/json": {"example": {
                "proposals": [_EXAMPLE], "numberMatched": 1, "numberReturned": 1}}}}})
def proposals(
    request: Request, ctx: CtxDep, _: Analyst,
    state: Annotated[str | None, Query(description="pending, accepted, rejected, "
                                       "auto_applied (comma-separated)",
                                       examples=["pending"])] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0, le=1_000_000_000)] = 0,
) -> JSONResponse:
    states = ogc.split_list(state)
    if states is not None and not states <= set(REVIEW_STATES):
        raise RequestError(400, "request.state", f"state {state!r}: one or more of "
                           f"{', '.join(REVIEW_STATES)}")
    found, n = review_of(ctx).proposals(states, limit, offset)
    return JSONResponse({"proposals": [proposal_doc(ctx, p) for p in found],
                         "numberMatched": n, "numberReturned": len(found),
                         "links": ogc.page_links(request, limit, offset, len(found), n)})


@router.get("/review/proposals/{proposal_id}", summary="One proposal, its change and every "
            "decision on it; the ETag to send back in If-Match",
            responses={200: {"content": {"application/json": {"example": {
                **_EXAMPLE, "decisions": []}}}, "headers": {"ETag": {
                    "description": "the proposal's id and version", "schema": {
                        "type": "string"}}}},
                       404: {"description": "No such proposal (review.not_found)"}})
def proposal(ctx: CtxDep, _: Analyst, proposal_id: ProposalId) -> JSONResponse:
    p = review_of(ctx).proposal(proposal_id)
    if p is None:
        raise RequestError(404, "review.not_found", f"no proposal {proposal_id}")
    return JSONResponse(proposal_doc(ctx, p, True), headers={"ETag": etag(p)})


@router.post("/review/proposals/{proposal_id}/{action}",
             summary="Accept, reject or reopen a proposal (admin), with a comment",
             responses={200: {"content": {"application/json": {"example": {
                 **_EXAMPLE, "state": "accepted", "version": 2, "etag": '"2.2"',
                 "decisions": [{"decision_id": 1, "action": "accept", "from": "pending",
                                "to": "accepted", "comment": "gone: checked on site",
                                "reviewer": "a1b2c3", "time": "2026-12-12T10:05:00Z"}]}}}},
                        404: {"description": "No such proposal or action (review.not_found, "
                                             "route.not_found)"},
                        409: {"description": "The action does not apply to its state "
                                             "(review.bad_transition)"},
                        412: {"description": "If-Match names another version (review.stale)"},
                        400: {"description": "If-Match is not an ETag (review.bad_if_match)"},
                       428: {"description": "If-Match missing (review.if_match_required)"}})
def decide(
    ctx: CtxDep, who: Admin, proposal_id: ProposalId, action: str,
    body: Annotated[DecisionIn | None, Body()] = None,
    if_match: Annotated[str | None, Header(description="the proposal's ETag",
                                           examples=['"2.1"'])] = None,
) -> JSONResponse:
    if action not in TRANSITIONS:
        raise RequestError(404, "route.not_found", f"no review action {action!r}; the actions are "
                           f"{', '.join(TRANSITIONS)}")
    version = _version_of(if_match, proposal_id)
    p = review_of(ctx).decide(proposal_id, action, who.key_id,
                              body.comment if body else "", version)
    return JSONResponse(proposal_doc(ctx, p, True), headers={"ETag": etag(p)})
