"""Every error response is ``application/problem+json`` (RFC 9457) with our stable ``code``:
the user's problems are 4xx with what to fix, our outages 503 with ``Retry-After``, a bug
500 without a stack trace."""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import compile_path

from hdmap.errors import (
    BundleError,
    ConfigError,
    HdmapError,
    InfraError,
    RequestError,
    ReviewError,
)

log = logging.getLogger("hdmap.api")
PROBLEM = "application/problem+json"
# what each refusal of the review's rules (hdmap.mapping.review) is in HTTP
REVIEW_STATUS = {"review.not_found": 404, "review.stale": 412, "review.bad_transition": 409,
                 "review.bad_action": 400}
TYPE_BASE = "https://hdmap.invalid/problems/"  # a stable URI per code (RFC 9457 "type")
TITLES = {400: "Bad request", 401: "Unauthorized", 403: "Forbidden", 404: "Not found",
          405: "Method not allowed", 409: "Conflict", 410: "Gone", 412: "Precondition failed",
          413: "Content too large", 415: "Unsupported media type", 422: "Unprocessable content",
          428: "Precondition required", 429: "Too many requests", 460: "Checksum mismatch",
          500: "Internal server error", 503: "Service unavailable"}


def problem(status: int, code: str, detail: str, title: str | None = None,
            headers: dict[str, str] | None = None, **extra: Any) -> JSONResponse:
    body = {"type": TYPE_BASE + code, "title": title or TITLES.get(status, code),
            "status": status, "detail": detail, "code": code, **extra}
    return JSONResponse(body, status_code=status, media_type=PROBLEM, headers=headers)


def allowed_methods(app: FastAPI, path: str) -> list[str]:
    """Every method some route of ``app`` serves at ``path``, and OPTIONS (answered for
    every path: :func:`install`'s 405 handler), sorted."""
    from hdmap.api.openapi import api_routes

    methods = {"OPTIONS"}
    for route in api_routes(app):
        if compile_path(route.path)[0].match(path):
            methods |= set(route.methods or ())
    return sorted(methods)


def install(app: FastAPI) -> None:
    @app.exception_handler(RequestError)
    async def _request(_: Request, exc: RequestError) -> JSONResponse:
        title = exc.title if exc.title != exc.code else None
        return problem(exc.status, exc.code, exc.detail, title, exc.headers, **exc.extra)

    @app.exception_handler(ReviewError)
    async def _review(_: Request, exc: ReviewError) -> JSONResponse:
        return problem(REVIEW_STATUS.get(exc.code, 409), exc.code, exc.detail, None, None,
                       **exc.extra)

    @app.exception_handler(BundleError)
    async def _bundle(_: Request, exc: BundleError) -> JSONResponse:
        return problem(422, exc.code, str(exc)[:2000], problems=exc.problems_dict()[:200])

    @app.exception_handler(InfraError)
    async def _infra(_: Request, exc: InfraError) -> JSONResponse:
        log.warning("503 %s: %s", exc.code, exc)
        return problem(503, exc.code, "a service we depend on is unavailable; try again "
                       "shortly", headers={"Retry-After": "5"})

    @app.exception_handler(ConfigError)
    async def _config(_: Request, exc: ConfigError) -> JSONResponse:
        log.error("configuration problem %s: %s", exc.code, exc)
        return problem(500, exc.code, "the service is misconfigured; the operators have the "
                       "details")

    @app.exception_handler(HdmapError)
    async def _other(_: Request, exc: HdmapError) -> JSONResponse:
        log.error("internal %s: %s", exc.code, exc)
        return problem(500, exc.code, "the service hit an internal limit; the operators have "
                       "the details")

    @app.exception_handler(RequestValidationError)
    async def _invalid(_: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [{"where": ".".join(str(p) for p in e.get("loc", ())),
                   "message": str(e.get("msg", ""))[:300]} for e in exc.errors()[:50]]
        return problem(400, "request.invalid", "the request does not fit the API: "
                       + "; ".join(f"{e['where']}: {e['message']}" for e in errors[:5]),
                       errors=errors)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> Response:
        headers = dict(exc.headers or {})
        if exc.status_code == 405:  # Starlette names the methods of one of the path's routes
            headers["Allow"] = ", ".join(allowed_methods(request.app, request.url.path))
            if request.method == "OPTIONS":  # RFC 9110 9.3.7: what the resource supports
                return Response(status_code=204, headers={"Allow": headers["Allow"]})
        code = {404: "route.not_found", 405: "route.method_not_allowed"}.get(
            exc.status_code, f"http.{exc.status_code}")
        return problem(exc.status_code, code, str(exc.detail)[:500], headers=headers)

    @app.exception_handler(Exception)
    async def _bug(_: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error")
        return problem(500, "internal.error", "an unexpected error; the operators have the "
                       "details")
