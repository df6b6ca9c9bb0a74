"""The map viewer served by the API: ``/viewer`` (the page), ``/viewer/static/...`` (Leaflet and
our JavaScript, shipped in the package) and ``/viewer/whoami`` (the caller's role, so the page
shows review buttons only to analysts and admins).

Mounted at the root, not under ``/v1``: ``app.include_router(viewer.router)``. The page itself
needs no key; it asks for one and sends it as ``Authorization: Bearer`` to ``/v1``.
"""

from __future__ import annotations

import base64
import hashlib
import re
from functools import cache
from urllib.parse import urlsplit

from fastapi import APIRouter, Response
from fastapi.responses import HTMLResponse

from hdmap.api.deps import AnyRole, CtxDep
from hdmap.errors import RequestError
from hdmap.viewer.render import render_served, static_bytes

router = APIRouter(tags=["viewer"])

STATIC_URL = "/viewer/static"
STATIC_FILES: dict[str, str] = {
    "viewer.js": "text/javascript; charset=utf-8",
    "viewer.css": "text/css; charset=utf-8",
    "leaflet/leaflet.js": "text/javascript; charset=utf-8",
    "leaflet/leaflet.css": "text/css; charset=utf-8",
    "leaflet/LICENSE": "text/plain; charset=utf-8",
    "leaflet/images/layers.png": "image/png",
    "leaflet/images/layers-2x.png": "image/png",
    "leaflet/images/marker-icon.png": "image/png",
    "leaflet/images/marker-icon-2x.png": "image/png",
    "leaflet/images/marker-shadow.png": "image/png",
}


def _tile_origin(tile_url: str | None) -> str:
    if not tile_url:
        return ""
    parts = urlsplit(tile_url.replace("{s}", "a"))
    host = parts.hostname or ""
    if "{s}" in tile_url:  # Leaflet's subdomains a, b, c
        host = "*." + host.split(".", 1)[1] if "." in host else host
    return f" {parts.scheme}://{host}" if parts.scheme in ("http", "https") and host else ""


@cache
def _page(tile_url: str | None, tile_attribution: str | None) -> tuple[str, str]:
    """The page and its Content-Security-Policy (the one inline script allowed by its hash)."""
    page = render_served(static_url=STATIC_URL, api_base="/v1", whoami_url="/viewer/whoami",
                         proposals_url="/v1/review/proposals", tile_url=tile_url,
                         tile_attribution=tile_attribution)
    inline = re.findall(r"<script>(.*?)</script>", page, flags=re.DOTALL)
    hashes = " ".join(
        f"'sha256-{base64.b64encode(hashlib.sha256(s.encode()).digest()).decode()}'"
        for s in inline)
    csp = (f"default-src 'self'; script-src 'self' {hashes}; style-src 'self'; "
           f"img-src 'self' blob: data:{_tile_origin(tile_url)}; connect-src 'self'; "
           "frame-ancestors 'none'; base-uri 'none'; form-action 'none'")
    return page, csp


@router.get("/viewer", response_class=HTMLResponse, include_in_schema=False)
def viewer_page(ctx: CtxDep) -> HTMLResponse:
    """The viewer; the basemap is the optional setting ``viewer_tile_url`` (none by default)."""
    tile_url: str | None = getattr(ctx.settings, "viewer_tile_url", None)
    attribution: str | None = getattr(ctx.settings, "viewer_tile_attribution", None)
    page, csp = _page(tile_url, attribution)
    return HTMLResponse(page, headers={"Content-Security-Policy": csp,
                                       "Cache-Control": "no-cache",
                                       "X-Content-Type-Options": "nosniff"})


@router.get("/viewer/static/{path:path}", include_in_schema=False)
def viewer_static(path: str) -> Response:
    """One of the files in :data:`STATIC_FILES` (nothing else under the package is reachable)."""
    media_type = STATIC_FILES.get(path)
    if media_type is None:
        raise RequestError(404, "viewer.no_such_file", f"no viewer file {path!r}")
    return Response(static_bytes(path), media_type=media_type,
                    headers={"Cache-Control": "public, max-age=3600",
                             "X-Content-Type-Options": "nosniff"})


@router.get("/viewer/whoami", include_in_schema=False)
def viewer_whoami(principal: AnyRole) -> dict[str, str | None]:
    """The calling key's id and role (and device), for the page to decide what to offer."""
    return {"key_id": principal.key_id, "role": principal.role,
            "device_id": principal.device_id}
