"""The phone collector: a web page (``/collect``, a PWA) that records a native session bundle
in the phone's browser and uploads it with tus.

Everything runs in the browser; this package only ships the files: the page, its JavaScript
and CSS, the PWA manifest and service worker, and two vendored npm releases (tus-js-client
4.3.1 and fflate 0.8.4, each with its LICENSE; tus/THIRD-PARTY-NOTICES lists the
packages tus.min.js bundles, with their licences). ``hdmap.api.routes.collect`` serves them.
See docs/collect.md.
"""

from __future__ import annotations

import json
from importlib import resources

STATIC_PACKAGE = "hdmap.collect"
VERSION = "0.1.0"  # the page's app_version is "hdmap-collect <VERSION>"

#: every file the page may load, with its media type (nothing else is served)
STATIC_FILES: dict[str, str] = {
    "collect.js": "text/javascript; charset=utf-8",
    "orientation.js": "text/javascript; charset=utf-8",
    "collect.css": "text/css; charset=utf-8",
    "codes.json": "application/json",  # what the page says per problem code (docs/collect.md)
    "tus/tus.min.js": "text/javascript; charset=utf-8",
    "tus/LICENSE": "text/plain; charset=utf-8",
    "tus/THIRD-PARTY-NOTICES": "text/plain; charset=utf-8",  # what tus.min.js bundles
    "fflate/fflate.min.js": "text/javascript; charset=utf-8",
    "fflate/LICENSE": "text/plain; charset=utf-8",
    "icon-192.png": "image/png",
    "icon-512.png": "image/png",
}


def static_bytes(name: str) -> bytes:
    """The bytes of one file under ``static/`` (``collect.js``, ``tus/tus.min.js``, ...)."""
    return (resources.files(STATIC_PACKAGE) / "static" / name).read_bytes()


def static_text(name: str) -> str:
    return static_bytes(name).decode("utf-8")


def problem_texts() -> dict[str, dict[str, str]]:
    """What the page tells a person per problem code: ``{code: {message, fix}}`` (the one
    source; docs/collect.md's table repeats it, checked by a test)."""
    texts: dict[str, dict[str, str]] = json.loads(static_text("codes.json"))
    return texts
