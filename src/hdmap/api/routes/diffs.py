"""Diffs of the map between two revisions or two times, over a bbox, in the manner of OSM's
augmented diffs: each object that changed, tagged ``create`` / ``modify`` (moved) /
``delete`` with its old and new position and the latest evidence. A GeoJSON
FeatureCollection, or a download (``f=geojson`` or ``f=gpkg``, GeoPackage via pyogrio).
Beside them, the history: ``/v1/revisions`` (one per applied session) and
``/v1/objects/{object_id}/history`` (every revision that touched an object, with the
sessions behind it)."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import pyogrio
import shapely
from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import JSONResponse, Response

from hdmap.api import ogc
from hdmap.api.deps import CtxDep, history_of, require
from hdmap.api.geojson import change_feature, object_feature
from hdmap.errors import RequestError
from hdmap.mapping.history import DiffEntry
from hdmap.ports import MapHistory

router = APIRouter(tags=["diffs and history"], dependencies=[Depends(require("analyst", "admin"))])
GPKG = "application/geopackage+sqlite3"


def diff_feature(e: DiffEntry) -> dict[str, Any]:
    at = e.new if e.new is not None else e.old
    assert at is not None
    ev = e.evidence
    return {"type": "Feature", "id": e.object_id, "geometry": ogc.point(at),
            "properties": {"action": e.action, "object_id": e.object_id, "class": e.cls,
                           "old": ogc.position(e.old), "new": ogc.position(e.new),
                           "revision": e.revision, "session_id": e.session_id,
                           "evidence": {"sessions": list(ev.sessions), "support": ev.support,
                                        "misses": ev.misses,
                                        "first_seen": ogc.rfc3339(ev.first_seen_ns),
                                        "last_seen": ogc.rfc3339(ev.last_seen_ns),
                                        "confidence": ev.confidence}}}


def _revision(h: MapHistory, text: str | None, default: int, name: str) -> int:
    """A revision number, or an RFC 3339 time (the last revision applied by then)."""
    if text is None or text == "":
        return default
    if text.isascii() and text.isdigit():  # '²'.isdigit() is True, int('²') fails
        if int(text) > ogc.DB_INT_MAX:
            raise RequestError(400, "request.diff_range", f"{name}={text[:40]!r}: revision "
                               f"numbers go up to {ogc.DB_INT_MAX}")
        return int(text)
    span = ogc.parse_datetime(text)
    if span is None or span.start_ns is None or span.start_ns != span.end_ns:
        raise RequestError(400, "request.diff_range", f"{name}={text!r}: a revision number or an "
                           "RFC 3339 instant expected")
    return h.revision_at(span.start_ns)


def write_gpkg(entries: list[DiffEntry], out: Path) -> None:
    """The diff as a GeoPackage layer of Point Z (at the new position, or the old one for a
    delete) with the action, the old and new positions and the evidence as columns."""
    def col(values: list[Any], dtype: Any = object) -> np.ndarray:
        return np.array(values, dtype=dtype)

    def coord(e: DiffEntry, which: str, i: int) -> float:
        p = e.old if which == "old" else e.new
        return float("nan") if p is None else p[i]

    geoms = col([shapely.to_wkb(shapely.Point(p[1], p[0], p[2])) for e in entries
                 for p in [e.new if e.new is not None else e.old] if p is not None])
    fields = ["object_id", "class", "action", "old_lon", "old_lat", "old_h", "new_lon",
              "new_lat", "new_h", "revision", "session_id", "sessions", "support", "misses",
              "confidence"]
    data = [col([e.object_id for e in entries]), col([e.cls for e in entries]),
            col([e.action for e in entries]),
            *[col([coord(e, w, i) for e in entries], np.float64)
              for w in ("old", "new") for i in (1, 0, 2)],
            col([e.revision for e in entries], np.int64), col([e.session_id for e in entries]),
            col([",".join(e.evidence.sessions) for e in entries]),
            col([e.evidence.support for e in entries], np.int64),
            col([e.evidence.misses for e in entries], np.int64),
            col([e.evidence.confidence for e in entries], np.float64)]
    pyogrio.raw.write(out, geoms, data, fields, driver="GPKG", crs="EPSG:4326",
                      geometry_type="Point Z", layer="diff")


_EXAMPLE = {"type": "FeatureCollection", "from_revision": 0, "to_revision": 8,
            "features": [{"type": "Feature", "id": "post-03",
                          "geometry": {"type": "Point", "coordinates": [-114.0715, 51.0467,
                                                                        1049.0]},
                          "properties": {"action": "delete", "object_id": "post-03",
                                         "class": "post",
                                         "old": {"lon": -114.0715, "lat": 51.0467, "h": 1049.0},
                                         "new": None, "revision": 4, "session_id": "s4",
                                         "evidence": {"sessions": [], "support": 0,
                                                      "misses": 4, "first_seen": None,
                                                      "last_seen": None,
                                                      "confidence": 0.8333}}}],
            "numberReturned": 1, "timeStamp": "2026-12-12T10:05:00Z"}


@router.get("/diff", summary="The map's net changes between two revisions or two times",
            response_class=JSONResponse,
            responses={200: {"content": {ogc.GEOJSON: {"example": _EXAMPLE},
                                         GPKG: {"schema": {"type": "string",
                                                           "format": "binary"}}},
                             "description": "GeoJSON FeatureCollection (or a download)"},
                       400: {"description": "A bad parameter (request.diff_range, request.bbox, "
                                            "request.format, request.parameter)"}})
def diff(
    request: Request, ctx: CtxDep,
    from_: Annotated[str | None, Query(alias="from", description="revision number or RFC 3339 "
                                       "time (default 0: the surveyed map)",
                                       examples=["3"])] = None,
    to: Annotated[str | None, Query(description="revision number or RFC 3339 time (default: "
                                    "the latest)", examples=["2026-12-12T12:00:00Z"])] = None,
    bbox: Annotated[str | None, Query(description="min lon, min lat, max lon, max lat, CRS84",
                                      examples=["-114.08,51.04,-114.06,51.05"])] = None,
    f: Annotated[str | None, Query(description="geojson or gpkg: a download (default: the "
                                   "GeoJSON document)")] = None,
) -> Response:
    ogc.check_params(request, {"from", "to", "bbox", "f"})
    box = ogc.parse_bbox(bbox)  # checked whatever the range (an empty diff too), as /items does
    h = history_of(ctx)
    revs = h.revisions()
    latest = revs[-1].revision if revs else 0
    a = _revision(h, from_, 0, "from")
    b = _revision(h, to, latest, "to")
    if a > b:
        raise RequestError(400, "request.diff_range", f"from={a} is after to={b}")
    entries = h.diff(a, b, box) if a < b else []
    name = f"hdmap-diff-{a}-{b}"
    if f == "gpkg":
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / f"{name}.gpkg"
            write_gpkg(entries, out)
            body = out.read_bytes()
        return Response(body, media_type=GPKG,
                        headers={"Content-Disposition": f'attachment; filename="{name}.gpkg"'})
    if f not in (None, "", "json", "geojson"):
        raise RequestError(400, "request.format", f"f={f!r}: geojson or gpkg")
    doc = {"type": "FeatureCollection", "from_revision": a, "to_revision": b,
           "features": [diff_feature(e) for e in entries], "numberReturned": len(entries),
           "timeStamp": ogc.now_rfc3339(),
           "links": [ogc.link(str(request.url), "self"),
                     ogc.link(ogc.url_with(request, f="gpkg"), "alternate", GPKG,
                              "this diff as a GeoPackage")]}
    headers = ({"Content-Disposition": f'attachment; filename="{name}.geojson"'}
               if f == "geojson" else None)
    return ogc.FastJSONResponse(doc, media_type=ogc.GEOJSON, headers=headers)


# -- history: the revisions, and one object's

@router.get("/revisions", summary="The map's revisions, oldest first",
            responses={200: {"content": {"application/json": {"example": {
                "revisions": [{"revision": 1, "session_id": "s1", "t": "2026-12-12T09:00:00Z",
                               "applied": "2026-12-12T10:00:00Z", "adds": 0, "deletes": 0,
                               "moves": 0, "keeps": 38}], "numberMatched": 1}}}}})
def revisions(ctx: CtxDep,
              limit: Annotated[int, Query(ge=1, le=10_000)] = 1000,
              offset: Annotated[int, Query(ge=0, le=1_000_000_000)] = 0) -> JSONResponse:
    revs = history_of(ctx).revisions()
    page = revs[offset:offset + limit]
    return JSONResponse({"revisions": [
        {"revision": r.revision, "session_id": r.session_id, "t": ogc.rfc3339(r.t_ns),
         "applied": ogc.rfc3339(r.applied_ns), "adds": r.n_adds, "deletes": r.n_deletes,
         "moves": r.n_moves, "keeps": r.n_keeps} for r in page],
        "numberMatched": len(revs), "numberReturned": len(page)})


@router.get("/objects/{object_id}/history",
            summary="Every revision that touched one object, with the sessions behind it",
            responses={404: {"description": "No such object (features.not_found)"}})
def object_history(ctx: CtxDep, object_id: str) -> JSONResponse:
    h = history_of(ctx)
    current = h.object(object_id)
    changes = h.object_history(object_id)
    if current is None and not changes:
        raise RequestError(404, "features.not_found", f"no object {object_id!r} in the map")
    doc: dict[str, Any] = {"object_id": object_id,
                           "object": None if current is None else object_feature(current),
                           "changes": {"type": "FeatureCollection",
                                       "features": [change_feature(c) for c in changes]}}
    return JSONResponse(doc)
