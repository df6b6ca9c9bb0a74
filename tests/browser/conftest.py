"""Headless Chromium for the viewer tests: Debian's /usr/bin/chromium driven by playwright.

Never `playwright install`: the browser is the distribution's (scripts/test-browser.sh).
Screenshots go to $HDMAP_ARTIFACTS (default tests/artifacts/, git-ignored).
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

CHROMIUM = os.environ.get("HDMAP_CHROMIUM", "/usr/bin/chromium")
ROOT = Path(__file__).resolve().parents[2]

sync_api = pytest.importorskip("playwright.sync_api", reason="playwright (dev extra) missing")
if not Path(CHROMIUM).exists():
    pytest.skip(f"no Chromium at {CHROMIUM}: run scripts/test-browser.sh",
                allow_module_level=True)


@dataclass
class PageLog:
    """What the page said: console errors, uncaught exceptions and every URL it requested."""

    errors: list[str] = field(default_factory=list)
    requests: list[str] = field(default_factory=list)
    failed: list[tuple[int, str]] = field(default_factory=list)  # (status, url), 4xx and 5xx

    def errors_but_no_evidence(self) -> list[str]:
        """The errors, less one "status of 404" console line per 404 the page got from
        ``/v1/changes/{id}/evidence`` (a change without evidence, or a server without the
        route: the page says "no evidence stored" and goes on; Chromium logs every failed
        load whatever the page does with it)."""
        n = sum(1 for status, url in self.failed
                if status == 404 and re.search(r"/v1/changes/[^/?]+/evidence$", url))
        out = []
        for e in self.errors:
            if n and "status of 404" in e:
                n -= 1
                continue
            out.append(e)
        return out


@pytest.fixture(scope="session")
def artifacts() -> Path:
    out = Path(os.environ.get("HDMAP_ARTIFACTS", ROOT / "tests" / "artifacts"))
    out.mkdir(parents=True, exist_ok=True)
    return out


@pytest.fixture(scope="session")
def browser() -> Iterator[Any]:
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def page_and_log(browser: Any) -> Iterator[tuple[Any, PageLog]]:
    context = browser.new_context(viewport={"width": 1200, "height": 800})
    page = context.new_page()
    log = PageLog()
    page.on("console", lambda m: log.errors.append(f"console: {m.text}")
            if m.type == "error" else None)
    page.on("pageerror", lambda e: log.errors.append(f"pageerror: {e}"))
    page.on("request", lambda r: log.requests.append(r.url))
    page.on("response", lambda r: log.failed.append((r.status, r.url))
            if r.status >= 400 else None)
    try:
        yield page, log
    finally:
        context.close()
