"""Evidence for a change (analyst or admin): the images that saw an added, kept or moved
object (a crop and a keyframe with the box, the nearest sighting per session) or that should
have seen a deleted one (the views of the sessions that missed it, its projected position
drawn, and why each pass counted), from the 12 most recent sessions behind it, with how many
were left out; each image at its own URL (never reused for other pixels) with a strong
``ETag`` (sha256 of the bytes) and ``Cache-Control: private, max-age=86400``;
``If-None-Match`` answers 304."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Header, Path
from fastapi.responses import JSONResponse, Response
from starlette.concurrency import run_in_threadpool

from hdmap.api import ogc
from hdmap.api.deps import Analyst, CtxDep, history_of
from hdmap.service.evidence import MAX_SESSIONS, change_evidence, evidence_image

router = APIRouter(tags=["evidence"])
CACHE = "private, max-age=86400"

_EX = "/v1/evidence/5b0c8f9e-6f0e-4a53-9c1e-2f6d7f3b1a01"
_ITEM = {"kind": "sighting", "session_id": "5b0c8f9e-6f0e-4a53-9c1e-2f6d7f3b1a01",
         "t_ns": 1780000012000000000, "range_m": 14.2, "confidence": 0.91,
         "url": _EX + ".crop-3.18a2b4c6d8e0f123.jpg",
         "width": 96, "height": 256, "why": None}
_MISS = {**_ITEM, "kind": "missed_view", "confidence": None,
         "url": _EX + ".miss-0.18a2b4d0e1f20456.jpg",
         "width": 320, "height": 180,
         "why": {"in_range": True, "in_view": True, "occluded": False}}
_ITEM_SCHEMA = {
    "type": "object",
    "required": ["kind", "session_id", "t_ns", "range_m", "confidence", "url", "width",
                 "height", "why"],
    "properties": {
        "kind": {"type": "string", "enum": ["sighting", "keyframe", "missed_view"]},
        "session_id": {"type": "string"},
        "t_ns": {"type": "integer", "description": "when the image was taken (Unix ns UTC)"},
        "range_m": {"type": ["number", "null"], "description": "camera to object (m)"},
        "confidence": {"type": ["number", "null"], "description": "the detection's (0-1)"},
        "url": {"type": "string"}, "width": {"type": "integer"},
        "height": {"type": "integer"},
        "why": {"anyOf": [{"type": "null"}, {
            "type": "object", "required": ["in_range", "in_view", "occluded"],
            "properties": {"in_range": {"type": "boolean"}, "in_view": {"type": "boolean"},
                           "occluded": {"type": "boolean"}}}]},
        "box": {"description": "a keyframe's: the detection's box in its pixels, [u0, v0, "
                               "u1, v1]", "type": "array", "items": {"type": "integer"},
                "minItems": 4, "maxItems": 4},
        "observation_id": {"type": "string"},
        "distance_m": {"type": "number", "description": "the observation from the change (m)"}}}
_COUNT = {"type": "integer", "minimum": 0}
_SCHEMA = {"type": "object", "required": ["change_id", "object_id", "cls", "action", "items",
                                          "sessions_total", "sessions_left_out",
                                          "observations_left_out"],
           "properties": {"change_id": {"type": "integer"}, "object_id": {"type": "string"},
                          "cls": {"type": "string"}, "action": {"type": "string"},
                          "items": {"type": "array", "items": _ITEM_SCHEMA},
                          "sessions_total": {**_COUNT, "description": "the sessions behind "
                                             "the change (that saw it; for a delete, that "
                                             "missed it)"},
                          "sessions_left_out": {**_COUNT, "description": "of those, not "
                                                f"looked into: only the {MAX_SESSIONS} most "
                                                "recently recorded are"},
                          "observations_left_out": {**_COUNT, "description": "nearby "
                                                    "observations of the sessions looked "
                                                    "into that are not listed (one, the "
                                                    "nearest, per session)"}}}


@router.get("/changes/{change_id}/evidence",
            summary="The images behind a change: sightings for an add, keep or move, the "
                    "views that missed it for a delete",
            responses={200: {"content": {"application/json": {"schema": _SCHEMA, "example": {
                "change_id": 41, "object_id": "add:post:5b0c8f9e", "cls": "post",
                "action": "add", "sessions_total": 14, "sessions_left_out": 2,
                "observations_left_out": 3, "items": [_ITEM, {
                    **_ITEM, "kind": "keyframe", "width": 256, "height": 144,
                    "url": _EX + ".view-40.18a2b4c6d8e0f123.jpg",
                    "box": [101, 52, 117, 96]}, _MISS]}}}},
                       404: {"description": "No such change (change.not_found)"}})
async def change_evidence_route(
        ctx: CtxDep, _: Analyst,
        change_id: Annotated[int, Path(ge=0, le=ogc.DB_INT_MAX)]) -> JSONResponse:
    doc = await run_in_threadpool(change_evidence, ctx, history_of(ctx), change_id)
    return JSONResponse(doc)


@router.get("/evidence/{key}.jpg", summary="One evidence image (JPEG), cacheable",
            response_class=Response,
            responses={200: {"content": {"image/jpeg": {"schema": {
                "type": "string", "format": "binary"}}},
                "headers": {"ETag": {"description": "sha256 of the bytes, quoted",
                                     "schema": {"type": "string"}},
                            "Cache-Control": {"description": CACHE,
                                              "schema": {"type": "string"}}}},
                       304: {"description": "Not modified: If-None-Match names this image"},
                       404: {"description": "No such image (evidence.not_found)"}})
async def evidence_image_route(
        ctx: CtxDep, _: Analyst, key: str,
        if_none_match: Annotated[str | None, Header(
            description="an ETag this image came with")] = None) -> Response:
    img = await run_in_threadpool(evidence_image, ctx, key)
    headers = {"ETag": img.etag, "Cache-Control": CACHE}
    if if_none_match is not None and _matches(if_none_match, img.etag):
        return Response(status_code=304, headers=headers)
    return Response(img.data, media_type="image/jpeg", headers=headers)


def _matches(if_none_match: str, etag: str) -> bool:
    tags = [t.strip().removeprefix("W/") for t in if_none_match.split(",")]
    return "*" in tags or etag in tags
