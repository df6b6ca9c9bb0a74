"""API keys (admin): create (the key is shown once), list, revoke."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, Request
from starlette.concurrency import run_in_threadpool

from hdmap.api.deps import Admin, CtxDep
from hdmap.errors import RequestError
from hdmap.service.keys import create_key, list_keys, revoke_key

router = APIRouter(tags=["keys"])


@router.post("/keys", status_code=201, summary="Create an API key (shown once)")
async def create(ctx: CtxDep, who: Admin,
                 role: Annotated[Literal["device", "analyst", "admin"], Body(embed=True)],
                 name: Annotated[str, Body(embed=True, max_length=128)] = "",
                 device_id: Annotated[str | None, Body(embed=True, max_length=128)] = None,
                 ) -> dict[str, Any]:
    p, key = await run_in_threadpool(create_key, ctx.engine, role, name, device_id)
    return {"key_id": p.key_id, "role": p.role, "device_id": p.device_id, "key": key}


@router.get("/keys", summary="API keys (never the keys themselves)")
async def index(ctx: CtxDep, who: Admin) -> dict[str, Any]:
    rows = await run_in_threadpool(list_keys, ctx.engine)
    return {"keys": [{**r, "created_at": str(r["created_at"]),
                      "revoked_at": None if r["revoked_at"] is None else str(r["revoked_at"])}
                     for r in rows]}


@router.delete("/keys/{key_id}", status_code=204, summary="Revoke an API key",
               responses={404: {"description": "No active key of that id (key.not_found)"}})
async def revoke(key_id: str, request: Request, ctx: CtxDep, who: Admin) -> None:
    """Revoke a key: at once in this API process; other processes stop accepting it within
    the 10 s they remember a checked key."""
    if not await run_in_threadpool(revoke_key, ctx.engine, key_id):
        raise RequestError(404, "key.not_found", f"no active key {key_id[:32]}")
    request.app.state.auth_cache.clear()
