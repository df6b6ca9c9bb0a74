"""The phone collector served by the API: ``/collect`` (the page), ``/collect/static/...``
(its JavaScript, CSS, icons and the vendored tus-js-client and fflate),
``/collect/manifest.webmanifest`` (the PWA manifest) and ``/collect/sw.js`` (the service worker
that caches the page so it opens offline once loaded).

Mounted at the root, not under ``/v1``. The page needs no key to load; the person pastes a
device key once and the page sends it as ``Authorization: Bearer`` to ``/v1/uploads`` and
``/v1/jobs``.
"""

from __future__ import annotations

import hashlib
from functools import cache

from fastapi import APIRouter, Response
from fastapi.responses import HTMLResponse

from hdmap.collect import STATIC_FILES, VERSION, static_bytes, static_text
from hdmap.errors import RequestError

router = APIRouter(tags=["collect"])

STATIC_URL = "/collect/static"
#: the page is sensors, a camera and uploads to its own origin; nothing inline, nothing else
CSP = ("default-src 'self'; script-src 'self'; style-src 'self'; worker-src 'self'; "
       "img-src 'self' blob: data:; media-src 'self' blob: mediastream:; connect-src 'self'; "
       "manifest-src 'self'; frame-ancestors 'none'; base-uri 'none'; form-action 'none'")
HEADERS = {"X-Content-Type-Options": "nosniff"}


@cache
def cache_version() -> str:
    """A digest of every shipped file: a new release gets a new service-worker cache."""
    h = hashlib.sha256(VERSION.encode())
    for name in sorted(STATIC_FILES):
        h.update(static_bytes(name))
    h.update(static_bytes("collect.html"))
    h.update(static_bytes("sw.js"))
    return h.hexdigest()[:16]


@router.get("/collect", response_class=HTMLResponse, include_in_schema=False)
def collect_page() -> HTMLResponse:
    page = static_text("collect.html").replace("{{static}}", STATIC_URL).replace(
        "{{version}}", VERSION)
    return HTMLResponse(page, headers={**HEADERS, "Content-Security-Policy": CSP,
                                       "Cache-Control": "no-cache"})


@router.get("/collect/sw.js", include_in_schema=False)
def collect_service_worker() -> Response:
    """The service worker, scoped to ``/collect`` (hence ``Service-Worker-Allowed``)."""
    files = ["/collect", "/collect/manifest.webmanifest",
             *(f"{STATIC_URL}/{name}" for name in STATIC_FILES
               if not name.endswith(("LICENSE", "NOTICES")))]
    body = static_text("sw.js").replace("{{cache}}", f"hdmap-collect-{cache_version()}").replace(
        "{{files}}", ", ".join(f'"{f}"' for f in files))
    return Response(body, media_type="text/javascript; charset=utf-8",
                    headers={**HEADERS, "Cache-Control": "no-cache",
                             "Service-Worker-Allowed": "/collect"})


@router.get("/collect/manifest.webmanifest", include_in_schema=False)
def collect_manifest() -> Response:
    return Response(static_bytes("manifest.webmanifest"),
                    media_type="application/manifest+json", headers=HEADERS)


@router.get("/collect/static/{path:path}", include_in_schema=False)
def collect_static(path: str) -> Response:
    """One of the files in :data:`STATIC_FILES` (nothing else under the package is reachable)."""
    media_type = STATIC_FILES.get(path)
    if media_type is None:
        raise RequestError(404, "collect.no_such_file", f"no collector file {path!r}")
    return Response(static_bytes(path), media_type=media_type,
                    headers={**HEADERS, "Cache-Control": "no-cache"})
