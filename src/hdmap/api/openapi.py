"""The OpenAPI document, completed so that a generated client works: the API key as a
security scheme (``Authorization: Bearer`` or ``X-API-Key``, as :mod:`hdmap.api.deps` reads
it) on every route whose dependencies ask for it, and on no other; ``Tus-Resumable`` a
required header of the tus routes; the query syntax (bbox, datetime, revisions, ids) as
patterns and the closed sets (job states, roles, review states and actions, change actions)
as enums; every error response documented as ``application/problem+json`` (the ``Problem``
schema, with an example of its code); and every request body and response without a
hand-written example given one generated from its schema. Checked by schemathesis with all
its checks against a real server (tests/reliability/test_openapi_schemathesis.py)."""

from __future__ import annotations

import copy
import re
from typing import Any

from fastapi import FastAPI, routing
from fastapi.dependencies.models import Dependant
from fastapi.openapi.utils import get_openapi
from fastapi.routing import APIRoute

from hdmap.api import ogc
from hdmap.api.deps import principal
from hdmap.api.routes.features import COLLECTIONS, REVISION_PATTERN
from hdmap.api.routes.review import ETAG_PATTERN
from hdmap.mapping.history import ACTIONS
from hdmap.mapping.review import REVIEW_STATES, TRANSITIONS
from hdmap.service.ingest import SESSION_ID, SHA256
from hdmap.service.tus import TUS_VERSION

PROBLEM_SCHEMA: dict[str, Any] = {
    "type": "object", "title": "Problem", "required": ["type", "title", "status", "code"],
    "description": "RFC 9457 problem details with our stable `code` (docs/service.md).",
    "properties": {"type": {"type": "string", "format": "uri"}, "title": {"type": "string"},
                   "status": {"type": "integer"}, "detail": {"type": "string"},
                   "code": {"type": "string"},
                   "problems": {"type": "array", "items": {"type": "object"}},
                   "errors": {"type": "array", "items": {"type": "object"}}},
    "additionalProperties": True}
ERRORS: dict[str, tuple[str, str, str]] = {
    "400": ("request.invalid", "Bad request", "the request does not fit the API: query.limit: "
            "Input should be less than or equal to 10000"),
    "401": ("auth.missing_key", "Unauthorized", "this route needs an API key: send "
            "'Authorization: Bearer <key>'"),
    "403": ("auth.forbidden", "Forbidden", "a device key cannot do this; it needs analyst or "
            "admin"),
    "404": ("job.not_found", "Not found", "no job job_0123456789abcdef0123"),
    "429": ("rate.limited", "Too many requests", "more than 600 requests a minute for this key"),
    "503": ("infra.database", "Service unavailable", "a service we depend on is unavailable; "
            "try again shortly"),
}
#: an example code for the other error statuses a route documents (tus, review)
OTHER_CODES = {"409": "upload.offset_mismatch", "410": "upload.expired", "412": "tus.version",
               "413": "upload.too_large", "415": "tus.content_type", "422": "zip.bad_zip",
               "428": "review.if_match_required", "460": "upload.checksum_mismatch",
               "501": "features.no_history"}
#: the API key, as hdmap.api.deps.api_key reads it: either header will do
SECURITY_SCHEMES: dict[str, Any] = {
    "bearerKey": {"type": "http", "scheme": "bearer",
                  "description": "an API key (hdmap keys create): Authorization: Bearer <key>"},
    "apiKeyHeader": {"type": "apiKey", "in": "header", "name": "X-API-Key",
                     "description": "the same API key in X-API-Key"}}
CODE_IN_TEXT = re.compile(r"\(([a-z_]+\.[a-z_.]+)[,)]")
KEY: list[dict[str, list[str]]] = [{"bearerKey": []}, {"apiKeyHeader": []}]
#: routes that can answer 422 (a bundle that cannot be processed); FastAPI's own 422 for
#: validation errors is a 400 problem here (request.invalid) and documented as such
BUNDLE_ROUTES = {("post", "/v1/uploads"), ("patch", "/v1/uploads/{upload_id}"),
                 ("post", "/v1/bundles")}


def _list_of(values: Any) -> dict[str, Any]:
    """A comma-separated list of some of ``values`` (``style: form, explode: false``)."""
    return {"type": "array", "uniqueItems": True,
            "items": {"type": "string", "enum": list(values)}}


def _optional(pattern: str) -> str:
    """``pattern`` or the empty string (an empty query value is taken as absent)."""
    return f"^({pattern.removeprefix('^').removesuffix('$')})?$"


#: the schema of parameters by (path, name) ("*": any path): what the server checks
PARAMETERS: dict[tuple[str, str], dict[str, Any]] = {
    ("*", "tus-resumable"): {"type": "string", "enum": [TUS_VERSION]},
    ("*", "upload-length"): {"type": "integer", "minimum": 1},
    ("*", "upload-offset"): {"type": "integer", "minimum": 0},
    ("*", "upload-checksum"): {"type": "string", "pattern": r"^(sha1|sha256) [A-Za-z0-9+/]+=*$"},
    ("/v1/bundles", "session_id"): {"type": "string", "pattern": SESSION_ID.pattern},
    ("/v1/bundles", "sha256"): {"type": "string", "pattern": SHA256.pattern},
    ("/v1/sessions/{session_id}", "session_id"): {"type": "string",
                                                  "pattern": SESSION_ID.pattern},
    ("/v1/review/proposals", "state"): _list_of(REVIEW_STATES),
    ("/v1/review/proposals/{proposal_id}/{action}", "action"): {
        "type": "string", "enum": list(TRANSITIONS)},
    ("*", "collection_id"): {"type": "string", "enum": list(COLLECTIONS)},
    ("*", "bbox"): {"type": "string", "pattern": _optional(ogc.BBOX_PATTERN)},
    ("*", "datetime"): {"type": "string", "pattern": _optional(ogc.DATETIME_PATTERN)},
    ("/v1/collections/{collection_id}/items", "limit"): {"type": "integer", "minimum": 1},
    ("/v1/collections/{collection_id}/items", "offset"): {
        "type": "integer", "minimum": 0, "maximum": ogc.OFFSET_MAX},
    ("*", "action"): _list_of(ACTIONS),
    ("*", "review_state"): _list_of(REVIEW_STATES),
    ("*", "revision"): {"type": "string", "pattern": _optional(REVISION_PATTERN)},
    ("*", "status"): {"type": "string", "enum": ["active", "deleted", ""]},
    ("*", "f"): {"type": "string", "enum": ["json", "geojson", ""]},
    ("/v1/diff", "f"): {"type": "string", "enum": ["json", "geojson", "gpkg", ""]},
    ("/v1/diff", "from"): {"type": "string",
                           "pattern": _optional(rf"[0-9]{{1,18}}|{ogc.INSTANT}")},
    ("/v1/diff", "to"): {"type": "string",
                         "pattern": _optional(rf"[0-9]{{1,18}}|{ogc.INSTANT}")},
    ("*", "if-match"): {"type": "string", "pattern": ETAG_PATTERN},
}
#: the collections' own query parameters: /items is documented once per collection
ITEMS = "/v1/collections/{collection_id}/items"
#: headers the tus routes require (the server answers 412 tus.version without them)
TUS_ROUTES = {("post", "/v1/uploads"), ("head", "/v1/uploads/{upload_id}"),
              ("patch", "/v1/uploads/{upload_id}"), ("delete", "/v1/uploads/{upload_id}")}


def _problem(status: str, code: str, title: str, detail: str) -> dict[str, Any]:
    return {"description": title, "content": {"application/problem+json": {
        "schema": {"$ref": "#/components/schemas/Problem"},
        "example": {"type": f"https://hdmap.invalid/problems/{code}", "title": title,
                    "status": int(status), "detail": detail, "code": code}}}}


def example_of(schema: dict[str, Any], components: dict[str, Any], depth: int = 0) -> Any:
    """A small example value that fits ``schema`` (refs, objects, arrays, unions, enums)."""
    if depth > 6:
        return None
    if "$ref" in schema:
        return example_of(components.get(schema["$ref"].rsplit("/", 1)[-1], {}), components,
                          depth + 1)
    for key in ("example", "default"):
        if key in schema and schema[key] is not None:
            return copy.deepcopy(schema[key])
    if schema.get("examples"):
        return copy.deepcopy(schema["examples"][0])
    if "enum" in schema:
        return schema["enum"][0]
    if "const" in schema:
        return schema["const"]
    for key in ("anyOf", "oneOf", "allOf"):
        if key in schema:
            options = [s for s in schema[key] if s.get("type") != "null"] or schema[key]
            return example_of(options[0], components, depth + 1)
    t = schema.get("type")
    if t == "object" or "properties" in schema:
        return {k: example_of(v, components, depth + 1)
                for k, v in schema.get("properties", {}).items()}
    if t == "array":
        return [example_of(schema.get("items", {}), components, depth + 1)]
    return {"string": "string", "integer": 0, "number": 0.0, "boolean": True}.get(
        str(t), "string" if schema.get("format") == "binary" else None)


def needs_key(route: Any) -> bool:
    """Whether the route's dependencies (its router's included) ask for an API key."""
    def asks(d: Dependant) -> bool:
        return d.call is principal or any(asks(sub) for sub in d.dependencies)
    return asks(route.dependant)


def api_routes(app: FastAPI) -> list[Any]:
    """Every API route with its effective path (FastAPI >= 0.16x keeps included routers
    as such, their routes reached through ``iter_route_contexts``)."""
    contexts = getattr(routing, "iter_route_contexts", None)
    if contexts is None:
        return [r for r in app.routes if isinstance(r, APIRoute)]
    return [c for c in contexts(app.routes) if isinstance(c.original_route, APIRoute)]


def keyed_operations(app: FastAPI) -> set[tuple[str, str]]:
    """``(method, path)`` of every operation that needs a key."""
    return {(m.lower(), r.path_format) for r in api_routes(app) if needs_key(r)
            for m in r.methods or ()}


def _parameters(path: str, method: str, op: dict[str, Any]) -> None:
    if (method, path) in TUS_ROUTES:  # OpenAPI ignores a Content-Type parameter: a body says
        op["parameters"] = [q for q in op.get("parameters", []) if q["name"] != "content-type"]
        if method == "patch":
            op["requestBody"] = {"required": True, "content": {
                "application/offset+octet-stream": {"schema": {"type": "string",
                                                               "format": "binary"}}}}
    for param in op.get("parameters", []):
        name = param["name"]
        schema = PARAMETERS.get((path, name)) or PARAMETERS.get(("*", name))
        if schema is None:
            continue
        described = {k: v for k, v in param.get("schema", {}).items()
                     if k in ("title", "description", "default")}
        param["schema"] = {**described, **copy.deepcopy(schema)}
        if schema.get("type") == "array":
            param["style"], param["explode"] = "form", False
            for key in ("example", "examples"):  # a comma-separated example: a list now
                if key in param:
                    value = param.pop(key)
                    param["example"] = str(value[0] if key == "examples" else value).split(",")
        if name == "if-match":
            param["required"] = True
            param["description"] = "the proposal's ETag; without it 428 review.if_match_required"
        if name in ("upload-length", "upload-metadata") and (method, path) in TUS_ROUTES:
            param["required"] = True  # tus creation: no Upload-Defer-Length here
        if name == "upload-offset":
            param["required"] = True
        if name == "tus-resumable" and (method, path) in TUS_ROUTES:
            param["required"] = True
            param["description"] = (f"the tus version, {TUS_VERSION}; without it "
                                    "412 tus.version")


def _items_per_collection(doc: dict[str, Any]) -> dict[str, str]:
    """``/v1/collections/{collection_id}/items`` as one path per collection, each with the
    query parameters that collection takes (another is 400 request.parameter, as OGC API -
    Features asks), as OGC API - Features documents do."""
    paths = doc.get("paths", {})
    if ITEMS not in paths:
        return {}
    template = paths.pop(ITEMS)
    made = {}
    for cid, c in COLLECTIONS.items():
        ops = copy.deepcopy(template)
        for op in ops.values():
            op["operationId"] = f"{op.get('operationId', 'items')}_{cid}"
            op["summary"] = f"{c.title} ({cid}) as GeoJSON"
            op["parameters"] = [q for q in op.get("parameters", []) if q["in"] != "path" and (
                q["name"] in ogc.ITEMS_PARAMS or q["name"] in c.params)]
        paths[f"/v1/collections/{cid}/items"] = ops
        made[f"/v1/collections/{cid}/items"] = ITEMS
    return made


def complete(doc: dict[str, Any], keyed: set[tuple[str, str]] | None = None) -> dict[str, Any]:
    """``doc`` completed; ``keyed``: the ``(method, path)`` operations that need a key
    (:func:`keyed_operations`; every one but OPTIONS when None)."""
    components = doc.setdefault("components", {}).setdefault("schemas", {})
    components["Problem"] = PROBLEM_SCHEMA
    doc["components"]["securitySchemes"] = SECURITY_SCHEMES
    route_of = _items_per_collection(doc)  # a documented path -> its route's path
    for path, ops in doc.get("paths", {}).items():
        route = route_of.get(path, path)
        for method, op in ops.items():
            if not isinstance(op, dict) or method == "parameters":
                continue
            responses = op.setdefault("responses", {})
            if "422" in responses and "HTTPValidationError" in str(responses["422"]):
                # FastAPI documents its validation errors as 422; ours are 400 problems
                # (request.invalid); 422 is a bundle that cannot be processed
                del responses["422"]
                if (method, path) in BUNDLE_ROUTES:
                    responses["422"] = _problem("422", "zip.bad_zip", "Unprocessable content",
                                                "the bundle cannot be processed: not a "
                                                "readable zip archive")
            needs_key = (method, route) in keyed if keyed is not None else method != "options"
            op["security"] = copy.deepcopy(KEY) if needs_key else []
            _parameters(route, method, op)
            for status, (code, title, detail) in ERRORS.items():
                if status in ("401", "403", "429") and not needs_key:
                    continue
                if status not in responses:
                    responses[status] = _problem(status, code, title, detail)
            for status, resp in responses.items():
                if status[:1] in ("4", "5") and "content" not in resp:  # a route's own error
                    desc = resp.get("description") or ERRORS.get(status, ("", status, ""))[1]
                    named = CODE_IN_TEXT.findall(desc)  # "... (job.finished)"
                    code = named[0] if named else ERRORS.get(status, (OTHER_CODES.get(
                        status, f"http.{status}"),))[0]
                    resp["description"] = desc
                    resp["content"] = _problem(status, code, desc, desc)["content"]
                for media in resp.get("content", {}).values():
                    if "example" not in media and "examples" not in media:
                        media["example"] = example_of(media.get("schema", {}), components)
            body = op.get("requestBody", {})
            for media in body.get("content", {}).values():
                if "example" not in media and "examples" not in media:
                    media["example"] = example_of(media.get("schema", {}), components)
    return doc


def install(app: FastAPI) -> None:
    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = complete(get_openapi(
                title=app.title, version=app.version, description=app.description,
                routes=app.routes, servers=app.servers), keyed_operations(app))
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
