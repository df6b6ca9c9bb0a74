"""The FastAPI application, built by :func:`create_app` from one :class:`AppContext`."""

from __future__ import annotations

import importlib
import logging

from fastapi import FastAPI

from hdmap.api import openapi, problems
from hdmap.api.deps import RateLimiter
from hdmap.config import load_settings
from hdmap.service.context import AppContext

log = logging.getLogger("hdmap.api")
# one module per area under hdmap.api.routes, each with a ``router``; mounted under /v1
ROUTES = ("uploads", "jobs", "keys", "features", "diffs", "review", "evidence", "ops", "viewer",
          "collect")


def create_app(ctx: AppContext | None = None) -> FastAPI:
    ctx = ctx or AppContext(load_settings())
    app = FastAPI(title="hdmap", version="1.0.0", openapi_url="/v1/openapi.json",
                  docs_url="/v1/docs", redoc_url=None,
                  description="Keep an HD road map up to date from phone recordings: "
                              "uploads (tus), jobs, the map and its changes (OGC API - "
                              "Features), review, operations. Every error is "
                              "application/problem+json with a stable `code`.")
    app.state.ctx = ctx
    app.state.limiter = RateLimiter(ctx.settings.rate_limit_per_minute)
    app.state.auth_cache = {}
    from hdmap.service.ops import UploadCounter

    app.state.upload_counter = UploadCounter()
    problems.install(app)
    openapi.install(app)
    from hdmap.api.routes import health

    app.include_router(health.router)
    for name in ROUTES:
        try:
            module = importlib.import_module(f"hdmap.api.routes.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"hdmap.api.routes.{name}":
                raise
            continue  # an area not built yet
        prefix = "" if name in ("viewer", "collect") else "/v1"
        app.include_router(module.router, prefix=prefix)
    return app
