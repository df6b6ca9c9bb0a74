"""The OpenAPI document, completed: every error response is documented as
``application/problem+json`` (the ``Problem`` schema, with an example), and every request
body and response without a hand-written example gets one generated from its schema, so
clients and generators see an example for each."""

from __future__ import annotations

import copy
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi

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
PUBLIC = {"/healthz", "/readyz"}
#: an example code for the other error statuses a route documents (tus, review)
OTHER_CODES = {"409": "upload.offset_mismatch", "410": "upload.expired", "412": "tus.version",
               "413": "upload.too_large", "415": "tus.content_type", "422": "zip.bad_zip",
               "428": "review.if_match_required", "460": "upload.checksum_mismatch"}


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


def complete(doc: dict[str, Any]) -> dict[str, Any]:
    components = doc.setdefault("components", {}).setdefault("schemas", {})
    components["Problem"] = PROBLEM_SCHEMA
    for path, ops in doc.get("paths", {}).items():
        for method, op in ops.items():
            if not isinstance(op, dict) or method == "parameters":
                continue
            responses = op.setdefault("responses", {})
            if "422" in responses and "HTTPValidationError" in str(responses["422"]):
                # FastAPI documents its validation errors as 422; ours are 400 problems
                # (request.invalid); 422 is a bundle that cannot be processed
                responses["422"] = _problem("422", "zip.bad_zip", "Unprocessable content",
                                            "the bundle cannot be processed: not a readable "
                                            "zip archive")
            needs_key = path not in PUBLIC and method != "options"
            for status, (code, title, detail) in ERRORS.items():
                if status in ("401", "403", "429") and not needs_key:
                    continue
                if status not in responses or "content" not in responses[status]:
                    responses[status] = _problem(status, code, title, detail)
                else:
                    for media in responses[status]["content"].values():
                        media.setdefault("example", {"type": "about:blank", "title": title,
                                                     "status": int(status), "code": code,
                                                     "detail": detail})
            for status, resp in responses.items():
                if status[:1] in ("4", "5") and "content" not in resp:  # a route's own error
                    code = OTHER_CODES.get(status, f"http.{status}")
                    resp["content"] = _problem(status, code, resp.get("description", code),
                                               resp.get("description", code))["content"]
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
                routes=app.routes, servers=app.servers))
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
