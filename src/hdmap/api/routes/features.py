"""The analysts' map API: OGC API - Features, Part 1 (Core, GeoJSON, OpenAPI 3.0) under /v1.

Collections: ``objects`` (the current HD map), ``changes`` (one feature per add, delete and
move, with positions before and after and the evidence), ``sessions`` (each processed
drive's trajectory). Every route needs an analyst or admin key. The GeoJSON is what
``docs/api.md`` documents (and the viewer reads).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import JSONResponse

from hdmap.api import ogc
from hdmap.api.deps import CtxDep, history_of, require
from hdmap.api.geojson import change_feature, object_feature, session_feature
from hdmap.errors import RequestError
from hdmap.mapping.history import (
    ACTIONS,
    MAP_ACTIONS,
    Box,
    ChangeFilter,
    ObjectFilter,
    TimeRange,
)
from hdmap.mapping.review import REVIEW_STATES
from hdmap.service.context import AppContext

router = APIRouter(tags=["features"], dependencies=[Depends(require("analyst", "admin"))])


# -- the collections

Items = tuple[list[dict[str, Any]], int]


@dataclass(frozen=True, slots=True)
class Collection:
    id: str
    title: str
    description: str
    params: frozenset[str]  # query parameters beyond bbox / datetime / limit / offset
    items: Callable[[AppContext, Request, Box | None, TimeRange | None, int, int], Items]
    item: Callable[[AppContext, str], dict[str, Any] | None]


REVISION_PATTERN = r"^(-?[0-9]{1,18}|(-?[0-9]{1,18})?\.\.(-?[0-9]{1,18})?)$"
_REVISION = re.compile(REVISION_PATTERN)


def _revisions_unchecked(text: str | None) -> tuple[int | None, int | None]:
    """``revision=N`` or a range ``A..B`` (an end may be left out)."""
    if not text:
        return None, None
    if not _REVISION.fullmatch(text):  # int() also takes ' 3', '+3', '3_0', Arabic digits
        raise RequestError(400, "request.revision", f"revision {text[:40]!r}: N or A..B expected")
    if ".." in text:
        a, b = text.split("..", 1)
        return (int(a) if a else None), (int(b) if b else None)
    n = int(text)
    return n, n


def _revisions(text: str | None) -> tuple[int | None, int | None]:
    """``revision=N`` or a range ``A..B`` (an end may be left out), each within the
    database's integers."""
    lo, hi = _revisions_unchecked(text)
    for n in (lo, hi):
        if n is not None and abs(n) > ogc.DB_INT_MAX:
            raise RequestError(400, "request.revision", f"revision {(text or '')[:40]!r}: "
                               f"numbers up to {ogc.DB_INT_MAX}")
    return lo, hi


def _objects(ctx: AppContext, request: Request, box: Box | None, time: TimeRange | None,
             limit: int, offset: int) -> Items:
    q = request.query_params
    status = q.get("status") or None
    if status not in (None, "active", "deleted"):
        raise RequestError(400, "request.status", f"status {status!r}: active or deleted")
    where = ObjectFilter(box=box, time=time, classes=ogc.split_list(q.get("class")),
                         status=status)
    found, n = history_of(ctx).objects(where, limit, offset)
    return [object_feature(s) for s in found], n


def _object(ctx: AppContext, fid: str) -> dict[str, Any] | None:
    s = history_of(ctx).object(fid)
    return None if s is None else object_feature(s)


def _changes(ctx: AppContext, request: Request, box: Box | None, time: TimeRange | None,
             limit: int, offset: int) -> Items:
    q = request.query_params
    actions = ogc.split_list(q.get("action")) or MAP_ACTIONS
    if not actions <= set(ACTIONS):
        raise RequestError(400, "request.action", f"action {q.get('action')!r}: one or more of "
                           f"{', '.join(ACTIONS)}")
    states = ogc.split_list(q.get("review_state"))
    if states is not None and not states <= set(REVIEW_STATES):
        raise RequestError(400, "request.review_state", f"review_state {q.get('review_state')!r}: "
                           f"one or more of {', '.join(REVIEW_STATES)}")
    rev_min, rev_max = _revisions(q.get("revision"))
    where = ChangeFilter(box=box, time=time, classes=ogc.split_list(q.get("class")),
                         actions=actions, session_id=q.get("session") or None,
                         rev_min=rev_min, rev_max=rev_max, review_states=states)
    found, n = history_of(ctx).changes(where, limit, offset)
    return [change_feature(c) for c in found], n


def _change(ctx: AppContext, fid: str) -> dict[str, Any] | None:
    if not (fid.isascii() and fid.isdigit()) or int(fid) > ogc.DB_INT_MAX:
        return None  # '²'.isdigit() is True; a number past SQLite's integers is no change
    c = history_of(ctx).change(int(fid))
    return None if c is None else change_feature(c)


def _track_meets(track: list[Any] | None, box: Box) -> bool:
    return bool(track) and any(box.contains((p[1], p[0], p[2])) for p in track or [])


def _sessions(ctx: AppContext, request: Request, box: Box | None, time: TimeRange | None,
              limit: int, offset: int) -> Items:
    device = request.query_params.get("device") or None
    rows = [r for r in ctx.sessions.with_jobs(device_id=device)
            if (box is None or _track_meets(r["trajectory"], box))
            and (time is None or time.overlaps(r["t_start_ns"], r["t_end_ns"]))]
    return [session_feature(r) for r in rows[offset:offset + limit]], len(rows)


def _session(ctx: AppContext, fid: str) -> dict[str, Any] | None:
    rows = ctx.sessions.with_jobs(session_id=fid)
    return session_feature(rows[0]) if rows else None


COLLECTIONS: dict[str, Collection] = {c.id: c for c in (
    Collection("objects", "HD map objects",
               "The current HD map: one point per object with its class, status, source, first "
               "and last seen, support, misses, the revision that last touched it and the "
               "sessions that saw or missed it. datetime selects objects whose first-to-last-"
               "seen span meets it. Filters: class, status.",
               frozenset({"class", "status"}), _objects, _object),
    Collection("changes", "Map changes",
               "One feature per add, delete and move the engine made: positions before and "
               "after, the evidence (sessions, support, misses, first and last seen, "
               "confidence), the revision, its session and applied time, the review state. "
               "datetime selects by the time the revision was applied. Filters: class, action "
               "(add, delete, move; keep and update for an object's full history), session, "
               "revision (N or A..B), review_state.",
               frozenset({"class", "action", "session", "revision", "review_state"}),
               _changes, _change),
    Collection("sessions", "Processed sessions",
               "Each processed drive's trajectory (LineString) with its device, start and end "
               "and its job. datetime selects sessions whose start-to-end span meets it. "
               "Filter: device.",
               frozenset({"device"}), _sessions, _session),
)}


def _collection(cid: str) -> Collection:
    c = COLLECTIONS.get(cid)
    if c is None:
        raise RequestError(404, "features.no_collection", f"no collection {cid!r}; the collections "
                           f"are {', '.join(COLLECTIONS)}")
    return c


def _base(request: Request) -> str:
    return str(request.url_for("landing")).rstrip("/")


def _collection_doc(request: Request, c: Collection) -> dict[str, Any]:
    base = _base(request)
    return {"id": c.id, "title": c.title, "description": c.description, "itemType": "feature",
            "crs": [ogc.CRS84],
            "extent": {"spatial": {"bbox": [[-180.0, -90.0, 180.0, 90.0]], "crs": ogc.CRS84},
                       "temporal": {"interval": [[None, None]],
                                    "trs": "http://www.opengis.net/def/uom/ISO-8601/0/Gregorian"}},
            "links": [ogc.link(f"{base}/collections/{c.id}", "self", "application/json",
                               c.title),
                      ogc.link(f"{base}/collections/{c.id}/items", "items", ogc.GEOJSON,
                               f"{c.title} as GeoJSON")]}


def _json(content: dict[str, Any], media_type: str = "application/json") -> JSONResponse:
    return ogc.FastJSONResponse(content, media_type=media_type)


_FEATURE_EXAMPLE = {
    "type": "Feature", "id": "17", "geometry": {"type": "Point",
                                                "coordinates": [-114.0712, 51.0466, 1049.0]},
    "properties": {"action": "add", "object_id": "add:s1:cone:0", "class": "cone",
                   "before": None, "after": {"lon": -114.0712, "lat": 51.0466, "h": 1049.0},
                   "evidence": {"sessions": ["s1", "s2", "s3"], "support": 3, "misses": 0,
                                "first_seen": "2026-12-12T09:00:00Z",
                                "last_seen": "2026-12-12T09:40:00Z", "confidence": 0.8},
                   "revision": 3, "session_id": "s3", "review_state": "auto_applied",
                   "proposal_id": None, "in_effect": True, "time": "2026-12-12T10:00:00Z"}}
_ITEMS_EXAMPLE = {"type": "FeatureCollection", "features": [_FEATURE_EXAMPLE],
                  "links": [{"href": "http://host/v1/collections/changes/items?limit=1",
                             "rel": "self", "type": ogc.GEOJSON},
                            {"href": "http://host/v1/collections/changes/items?limit=1&offset=1",
                             "rel": "next", "type": ogc.GEOJSON}],
                  "timeStamp": "2026-12-12T10:05:00Z", "numberMatched": 4,
                  "numberReturned": 1}


def _geojson_response(example: dict[str, Any]) -> dict[int | str, dict[str, Any]]:
    return {200: {"content": {ogc.GEOJSON: {"example": example}},
                  "description": "GeoJSON (RFC 7946), CRS84"},
            400: {"description": "A bad query parameter (request.bbox, request.datetime, "
                                 "request.limit, request.parameter, ...)"},
            404: {"description": "No such collection or feature (features.no_collection, "
                                 "features.not_found)"}}


@router.get("/", name="landing", summary="Landing page (OGC API - Features)",
            response_class=JSONResponse, responses={200: {"content": {"application/json": {
                "example": {"title": "hdmap", "links": [{"href": "http://host/v1/conformance",
                                                         "rel": "conformance"}]}}}}})
def landing(request: Request) -> JSONResponse:
    base = _base(request)
    app = request.app
    root = str(request.base_url).rstrip("/")
    links = [ogc.link(f"{base}/", "self", "application/json", "this document"),
             ogc.link(root + (app.openapi_url or "/openapi.json"), "service-desc",
                      ogc.OPENAPI_JSON, "the API definition"),
             ogc.link(f"{base}/conformance", "conformance", "application/json",
                      "conformance classes"),
             ogc.link(f"{base}/collections", "data", "application/json", "the collections")]
    if app.docs_url:
        links.append(ogc.link(root + app.docs_url, "service-doc", "text/html",
                              "the API documentation"))
    return _json({"title": "hdmap: the HD map, its changes and the sessions behind them",
                  "description": "OGC API - Features (Part 1: Core, GeoJSON, OpenAPI 3.0)",
                  "links": links})


@router.get("/conformance", summary="Conformance classes", response_class=JSONResponse,
            responses={200: {"content": {"application/json": {
                "example": {"conformsTo": list(ogc.CONFORMANCE)}}}}})
def conformance() -> JSONResponse:
    return _json({"conformsTo": list(ogc.CONFORMANCE)})


@router.get("/collections", summary="The collections: objects, changes, sessions",
            response_class=JSONResponse)
def collections(request: Request) -> JSONResponse:
    base = _base(request)
    return _json({"links": [ogc.link(f"{base}/collections", "self", "application/json")],
                  "collections": [_collection_doc(request, c) for c in COLLECTIONS.values()]})


@router.get("/collections/{collection_id}", summary="One collection",
            response_class=JSONResponse)
def collection(request: Request, collection_id: str) -> JSONResponse:
    return _json(_collection_doc(request, _collection(collection_id)))


@router.get("/collections/{collection_id}/items", summary="Features of a collection",
            response_class=JSONResponse, responses=_geojson_response(_ITEMS_EXAMPLE))
def items(
    request: Request, ctx: CtxDep, collection_id: str,
    bbox: Annotated[str | None, Query(description="min lon, min lat, max lon, max lat (or 6 "
                                      "numbers with heights), CRS84",
                                      examples=["-114.08,51.04,-114.06,51.05"])] = None,
    datetime: Annotated[str | None, Query(description="RFC 3339 instant or interval (.. for "
                                          "an open end)",
                                          examples=["2026-12-12T00:00:00Z/.."])] = None,
    limit: Annotated[str | None, Query(description="1-10000 (default 10; larger values are "
                                       "taken as 10000)", examples=["100"])] = None,
    offset: Annotated[str | None, Query(description="features to skip (paging)",
                                        examples=["0"])] = None,
    cls: Annotated[str | None, Query(alias="class", description="objects, changes: classes, "
                                     "comma-separated", examples=["cone,post"])] = None,
    action: Annotated[str | None, Query(description="changes: add, delete, move (keep, "
                                        "update)", examples=["add,delete"])] = None,
    session: Annotated[str | None, Query(description="changes: the session whose revision "
                                         "made them")] = None,
    revision: Annotated[str | None, Query(description="changes: N or A..B",
                                          examples=["3..7"])] = None,
    review_state: Annotated[str | None, Query(description="changes: pending, accepted, "
                                              "rejected, auto_applied")] = None,
    status: Annotated[str | None, Query(description="objects: active or deleted")] = None,
    device: Annotated[str | None, Query(description="sessions: the device")] = None,
    f: Annotated[str | None, Query(description="json or geojson (the only encoding)")] = None,
) -> JSONResponse:
    c = _collection(collection_id)
    ogc.check_params(request, ogc.ITEMS_PARAMS | c.params)
    if f not in (None, "", "json", "geojson"):
        raise RequestError(400, "request.format", f"f={f!r}: only json / geojson")
    lim, off = ogc.parse_limit(limit), ogc.parse_offset(offset)
    feats, matched = c.items(ctx, request, ogc.parse_bbox(bbox), ogc.parse_datetime(datetime),
                             lim, off)
    return _json(ogc.feature_collection(request, feats, matched, lim, off), ogc.GEOJSON)


@router.get("/collections/{collection_id}/items/{feature_id}", summary="One feature",
            response_class=JSONResponse, responses=_geojson_response(_FEATURE_EXAMPLE))
def item(request: Request, ctx: CtxDep, collection_id: str, feature_id: str) -> JSONResponse:
    c = _collection(collection_id)
    ogc.check_params(request, {"f"})
    feat = c.item(ctx, feature_id)
    if feat is None:
        raise RequestError(404, "features.not_found", f"no feature {feature_id!r} in {c.id}")
    base = _base(request)
    feat["links"] = [ogc.link(str(request.url), "self"),
                     ogc.link(f"{base}/collections/{c.id}", "collection", "application/json")]
    return _json(feat, ogc.GEOJSON)
