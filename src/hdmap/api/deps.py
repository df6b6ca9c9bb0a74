"""FastAPI dependencies: the process's :class:`AppContext` and who is calling (an API key in
``Authorization: Bearer <key>`` or ``X-API-Key``), with roles and a per-key rate limit."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Annotated

from fastapi import Depends, Request
from starlette.concurrency import run_in_threadpool

from hdmap.errors import RequestError
from hdmap.ports import MapHistory
from hdmap.service.context import AppContext
from hdmap.service.keys import Principal, authenticate

AUTH_CACHE_S = 10.0  # a known key is looked up again after this long (so a revoked key
#                      stops working within it); unknown keys are always looked up


def get_ctx(request: Request) -> AppContext:
    ctx: AppContext = request.app.state.ctx
    return ctx


CtxDep = Annotated[AppContext, Depends(get_ctx)]


def history_of(ctx: AppContext) -> MapHistory:
    """The map store's history (the features, diffs and review routes read it), or a 501."""
    store = ctx.map_store
    if not isinstance(store, MapHistory):
        raise RequestError(501, "features.no_history", "this map store keeps no history")
    return store


def api_key(request: Request) -> str | None:
    auth = request.headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        return auth[7:].strip()
    return request.headers.get("x-api-key")


class RateLimiter:
    """A token bucket per key: ``per_minute`` requests, refilled continuously."""

    def __init__(self, per_minute: int) -> None:
        self.rate = per_minute / 60.0
        self.capacity = float(per_minute)
        self._buckets: dict[str, tuple[float, float]] = {}
        self._lock = threading.Lock()

    def take(self, key_id: str) -> float:
        """0 if allowed, else the seconds until the next request is."""
        now = time.monotonic()
        with self._lock:
            tokens, last = self._buckets.get(key_id, (self.capacity, now))
            tokens = min(self.capacity, tokens + (now - last) * self.rate)
            if tokens >= 1:
                self._buckets[key_id] = (tokens - 1, now)
                return 0.0
            self._buckets[key_id] = (tokens, now)
            return (1 - tokens) / self.rate


async def principal(request: Request, ctx: CtxDep) -> Principal:
    key = api_key(request)
    if not key:
        raise RequestError(401, "auth.missing_key", "this route needs an API key: send "
                           "'Authorization: Bearer <key>' (hdmap keys create)",
                           headers={"WWW-Authenticate": "Bearer"})
    cache: dict[str, tuple[float, Principal]] = request.app.state.auth_cache
    hit = cache.get(key)
    if hit is not None and time.monotonic() - hit[0] < AUTH_CACHE_S:
        who: Principal | None = hit[1]
    else:
        who = await run_in_threadpool(authenticate, ctx.engine, key)
        if who is not None:
            if len(cache) > 10_000:
                cache.clear()
            cache[key] = (time.monotonic(), who)
    if who is None:
        raise RequestError(401, "auth.invalid_key", "the API key is unknown or revoked",
                           headers={"WWW-Authenticate": "Bearer"})
    limiter: RateLimiter = request.app.state.limiter
    wait = limiter.take(who.key_id)
    if wait > 0:
        raise RequestError(429, "rate.limited", f"more than {ctx.settings.rate_limit_per_minute}"
                           " requests a minute for this key; slow down",
                           headers={"Retry-After": str(max(1, round(wait)))})
    request.state.principal = who
    return who


def require(*roles: str) -> Callable[..., object]:
    """A dependency: the caller, who must hold one of ``roles``."""
    async def dep(who: Annotated[Principal, Depends(principal)]) -> Principal:
        if who.role not in roles:
            raise RequestError(403, "auth.forbidden", f"a {who.role} key cannot do this; it "
                               f"needs {' or '.join(roles)}")
        return who

    dep.roles = roles  # type: ignore[attr-defined]  # read by the route-auth test
    return dep


Device = Annotated[Principal, Depends(require("device", "admin"))]
Analyst = Annotated[Principal, Depends(require("analyst", "admin"))]
AnyRole = Annotated[Principal, Depends(require("device", "analyst", "admin"))]
Admin = Annotated[Principal, Depends(require("admin"))]
