"""The viewer page as HTML: standalone (everything inlined, data embedded) or served by the API.

Pure functions of their arguments and the files under ``static/``; nothing here touches the
network. The standalone file works offline from ``file://``: Leaflet's JavaScript and CSS (with
its images as ``data:`` URIs), our JavaScript and CSS, and the three FeatureCollections are all
inside the one HTML string.
"""

from __future__ import annotations

import base64
import hashlib
import html
import json
import re
from collections.abc import Mapping
from functools import cache
from importlib import resources
from typing import Any, Literal

from hdmap.errors import HdmapError

STATIC_PACKAGE = "hdmap.viewer"
LEAFLET_VERSION = "1.9.4"

FeatureCollection = Mapping[str, Any]


class ViewerDataError(HdmapError):
    """What was given to draw is not a GeoJSON FeatureCollection."""

    code = "viewer.not_feature_collection"


@cache
def _static_text(name: str) -> str:
    return (resources.files(STATIC_PACKAGE) / "static" / name).read_text(encoding="utf-8")


@cache
def static_bytes(name: str) -> bytes:
    """The bytes of one file under ``static/`` (``leaflet/leaflet.js``, ``viewer.js``, ...)."""
    return (resources.files(STATIC_PACKAGE) / "static" / name).read_bytes()


def static_dir() -> str:
    """The directory holding the viewer's static files (for serving them)."""
    return str(resources.files(STATIC_PACKAGE) / "static")


def _json_for_script(value: object) -> str:
    """JSON safe inside ``<script>``: no ``</script>``, ``<!--`` or line separators can end it."""
    text = json.dumps(value, ensure_ascii=False, allow_nan=False, separators=(",", ":"))
    return (text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")
            .replace("\u2028", "\\u2028").replace("\u2029", "\\u2029"))


def _script_safe(code: str) -> str:
    """JavaScript text safe to inline in ``<script>`` (a ``</script`` would end the element)."""
    return re.sub(r"</(script)", r"<\\/\1", code, flags=re.IGNORECASE)


def _style_safe(css: str) -> str:
    return re.sub(r"</(style)", r"<\\/\1", css, flags=re.IGNORECASE)


def _leaflet_css_inlined() -> str:
    """Leaflet's CSS with ``url(images/x.png)`` replaced by ``data:`` URIs."""

    def data_uri(match: re.Match[str]) -> str:
        png = static_bytes(f"leaflet/images/{match.group(1)}")
        return f"url(data:image/png;base64,{base64.b64encode(png).decode('ascii')})"

    css = _static_text("leaflet/leaflet.css")
    return re.sub(r"url\(images/([A-Za-z0-9_.-]+\.png)\)", data_uri, css)


def _feature_collection(fc: FeatureCollection | None, name: str) -> dict[str, Any]:
    if fc is None:
        return {"type": "FeatureCollection", "features": []}
    features = fc.get("features")
    if fc.get("type") != "FeatureCollection" or not isinstance(features, list):
        raise ViewerDataError(
            f"{name}: expected a GeoJSON FeatureCollection with a 'features' list")
    return {"type": "FeatureCollection", "features": features}


def _page(title: str, head: str, body_end: str) -> str:
    return (_static_text("viewer.html").replace("{{TITLE}}", html.escape(title))
            .replace("{{HEAD}}", head).replace("{{BODY_END}}", body_end))


def _config(mode: Literal["standalone", "api"], title: str, tile_url: str | None,
            tile_attribution: str | None, **extra: object) -> dict[str, object]:
    return {"mode": mode, "title": title, "tileUrl": tile_url,
            "tileAttribution": tile_attribution, **extra}


def render_standalone(objects_fc: FeatureCollection | None, changes_fc: FeatureCollection | None,
                      sessions_fc: FeatureCollection | None, title: str = "hdmap map viewer",
                      tile_url: str | None = None, tile_attribution: str | None = None) -> str:
    """One self-contained HTML file showing the three collections; no review buttons.

    The collections are the API's GeoJSON (``objects``, ``changes``, ``sessions``; see
    docs/viewer.md); ``None`` stands for an empty one. ``tile_url`` (an XYZ template such as
    ``https://tile.openstreetmap.org/{z}/{x}/{y}.png``) adds a basemap, which needs the network;
    without it the page has no outside reference at all.
    """
    data = {"objects": _feature_collection(objects_fc, "objects"),
            "changes": _feature_collection(changes_fc, "changes"),
            "sessions": _feature_collection(sessions_fc, "sessions")}
    config = _config("standalone", title, tile_url, tile_attribution, data=data)
    head = (f"<style>\n{_style_safe(_leaflet_css_inlined())}\n</style>\n"
            f"<style>\n{_style_safe(_static_text('viewer.css'))}\n</style>")
    body_end = (f"<script>\n{_script_safe(_static_text('leaflet/leaflet.js'))}\n</script>\n"
                f"<script>window.HDMAP_VIEWER_CONFIG = {_json_for_script(config)};</script>\n"
                f"<script>\n{_script_safe(_static_text('viewer.js'))}\n</script>")
    return _page(title, head, body_end)


def render_served(static_url: str = "/viewer/static", api_base: str = "/v1",
                  whoami_url: str | None = "/viewer/whoami",
                  proposals_url: str = "/v1/review/proposals", title: str = "hdmap map viewer",
                  tile_url: str | None = None, tile_attribution: str | None = None) -> str:
    """The page the API serves at ``/viewer``: static files by URL, data read from the API,
    review decisions sent to ``proposals_url/{id}/accept|reject``."""
    config = _config("api", title, tile_url, tile_attribution, apiBase=api_base,
                     whoamiUrl=whoami_url, proposalsUrl=proposals_url)
    s = html.escape(static_url.rstrip("/"), quote=True)

    def url(name: str) -> str:  # ?v=<content hash>: a new release is never read from a cache
        return f"{s}/{name}?v={hashlib.sha256(static_bytes(name)).hexdigest()[:12]}"

    head = (f'<link rel="stylesheet" href="{url("leaflet/leaflet.css")}">\n'
            f'<link rel="stylesheet" href="{url("viewer.css")}">')
    body_end = (f'<script src="{url("leaflet/leaflet.js")}"></script>\n'
                f"<script>window.HDMAP_VIEWER_CONFIG = {_json_for_script(config)};</script>\n"
                f'<script src="{url("viewer.js")}"></script>')
    return _page(title, head, body_end)
