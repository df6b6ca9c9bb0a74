"""The standalone viewer of a running service: read the three collections through the API
(following ``rel=next``) and write them into one offline HTML file."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import httpx

from hdmap.errors import HdmapError
from hdmap.viewer.render import render_standalone

COLLECTIONS = ("objects", "changes", "sessions")
MAX_PAGES = 10_000


class ViewerFetchError(HdmapError):
    """The API refused or failed a collection request; ``code`` is the API's problem code
    when it sent one (``auth.invalid_key``, ...), else ``viewer.fetch_failed``."""

    def __init__(self, message: str, code: str = "viewer.fetch_failed",
                 status: int | None = None) -> None:
        self.code = code
        self.status = status
        super().__init__(message)


def _problem(r: httpx.Response, url: str) -> ViewerFetchError:
    code, detail = "viewer.fetch_failed", r.text[:200]
    try:
        body = r.json()
    except ValueError:
        body = None
    if isinstance(body, dict):
        code = str(body.get("code") or code)
        detail = str(body.get("detail") or body.get("title") or detail)
    return ViewerFetchError(f"{url}: {r.status_code} {code}: {detail}", code, r.status_code)


def fetch_collection(client: httpx.Client, api_url: str, collection: str,
                     bbox: Sequence[float] | None = None, limit: int = 10_000,
                     ) -> dict[str, Any]:
    """Every feature of ``/v1/collections/{collection}/items`` as one FeatureCollection.

    ``api_url`` is the service's root (``http://127.0.0.1:8000``); the client carries the key.
    """
    params: dict[str, str] = {"limit": str(limit)}
    if bbox is not None:
        params["bbox"] = ",".join(f"{v:.9g}" for v in bbox)
    url: str | None = f"{api_url.rstrip('/')}/v1/collections/{collection}/items"
    features: list[dict[str, Any]] = []
    for _ in range(MAX_PAGES):
        if url is None:
            return {"type": "FeatureCollection", "features": features}
        try:
            r = client.get(url, params=params)
        except httpx.HTTPError as exc:
            raise ViewerFetchError(f"{url}: {exc}") from exc
        if r.status_code != 200:
            raise _problem(r, url)
        doc = r.json()
        features += doc.get("features", [])
        url = next((str(link["href"]) for link in doc.get("links", [])
                    if link.get("rel") == "next"), None)
        params = {}  # a next link carries its own query
    raise ViewerFetchError(f"{collection}: more than {MAX_PAGES} pages", "viewer.too_many_pages")


def fetch_collections(api_url: str, api_key: str, bbox: Sequence[float] | None = None,
                      timeout_s: float = 60.0) -> dict[str, dict[str, Any]]:
    """``{"objects": fc, "changes": fc, "sessions": fc}`` read with an analyst or admin key."""
    headers = {"Authorization": f"Bearer {api_key}"}
    with httpx.Client(headers=headers, timeout=timeout_s) as client:
        return {c: fetch_collection(client, api_url, c, bbox) for c in COLLECTIONS}


def export_viewer(api_url: str, api_key: str, out: Path, title: str = "hdmap map viewer",
                  bbox: Sequence[float] | None = None, tile_url: str | None = None,
                  tile_attribution: str | None = None) -> dict[str, int]:
    """Write the standalone viewer of the service at ``api_url`` to ``out``; returns the
    number of features per collection."""
    fcs = fetch_collections(api_url, api_key, bbox)
    html = render_standalone(fcs["objects"], fcs["changes"], fcs["sessions"], title=title,
                             tile_url=tile_url, tile_attribution=tile_attribution)
    out.write_text(html, encoding="utf-8")
    return {c: len(fc["features"]) for c, fc in fcs.items()}
