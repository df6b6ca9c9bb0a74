"""The viewer's HTML (hdmap.viewer.render): what goes in the page and how it is escaped.
What the page does with it is tested in a real browser (tests/browser)."""

from __future__ import annotations

import base64
import hashlib
import html.parser
import json
import re

import pytest

from hdmap.viewer import render_served, render_standalone
from hdmap.viewer.render import ViewerDataError, static_bytes


class Scripts(html.parser.HTMLParser):
    """The page's <script> elements as an HTML parser (the standard library's) sees them."""

    def __init__(self) -> None:
        super().__init__()
        self.inline: list[str] = []
        self.src: list[str] = []
        self._in = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if tag == "script":
            src = dict(attrs).get("src")
            if src:
                self.src.append(src)
            else:
                self._in = True
                self.inline.append("")

    def handle_endtag(self, tag: str) -> None:
        if tag == "script":
            self._in = False

    def handle_data(self, data: str) -> None:
        if self._in:
            self.inline[-1] += data


def parse(page: str) -> Scripts:
    p = Scripts()
    p.feed(page)
    return p


def config_of(page: str) -> dict[str, object]:
    for s in parse(page).inline:
        m = re.fullmatch(r"window\.HDMAP_VIEWER_CONFIG = (.*);", s.strip(), flags=re.DOTALL)
        if m:
            doc: dict[str, object] = json.loads(m.group(1))
            return doc
    raise AssertionError("no config script")


def test_hostile_strings_cannot_end_the_script_element() -> None:
    evil = "</script><script>alert(1)</script><!-- \u2028 & >"
    fc = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "id": evil, "geometry": {"type": "Point", "coordinates": [0, 0, 0]},
         "properties": {"class": evil}}]}
    page = render_standalone(fc, None, None, title=evil)
    scripts = parse(page)
    assert len(scripts.inline) == 3 and scripts.src == []  # leaflet, config, viewer
    config = config_of(page)
    assert config["data"]["objects"]["features"][0]["properties"]["class"] == evil  # type: ignore[index]
    assert "<title>&lt;/script&gt;" in page


def test_standalone_inlines_everything_and_images_as_data_uris() -> None:
    page = render_standalone(None, None, None)
    assert "url(images/" not in page
    png = base64.b64encode(static_bytes("leaflet/images/layers.png")).decode()
    assert f"url(data:image/png;base64,{png})" in page
    assert static_bytes("leaflet/leaflet.js").decode() in page  # unchanged
    assert config_of(page)["mode"] == "standalone"
    links = re.findall(r"<link\b[^>]*>", page)
    assert links == ['<link rel="icon" href="data:,">'] and "<img" not in page


def test_served_page_loads_its_files_by_url() -> None:
    page = render_served(static_url="/viewer/static", proposals_url="/v1/review/proposals")
    scripts = parse(page)
    assert [re.sub(r"\?v=[0-9a-f]{12}$", "", u) for u in scripts.src] == [
        "/viewer/static/leaflet/leaflet.js", "/viewer/static/viewer.js"]
    version = hashlib.sha256(static_bytes("viewer.js")).hexdigest()[:12]
    assert scripts.src[1].endswith(f"?v={version}")  # changes with the file: no stale cache
    config = config_of(page)
    assert config["mode"] == "api" and config["proposalsUrl"] == "/v1/review/proposals"
    assert config["whoamiUrl"] == "/viewer/whoami" and config["tileUrl"] is None


@pytest.mark.parametrize("bad", [{"type": "Feature"}, {"type": "FeatureCollection"},
                                 {"type": "FeatureCollection", "features": {}}])
def test_not_a_feature_collection_is_a_coded_error(bad: dict[str, object]) -> None:
    with pytest.raises(ViewerDataError) as e:
        render_standalone(bad, None, None)
    assert e.value.code == "viewer.not_feature_collection"


def test_the_served_csp_allows_exactly_the_inline_config() -> None:
    pytest.importorskip("fastapi")
    from hdmap.api.routes.viewer import _page, _tile_origin

    page, csp = _page("https://{s}.tile.example.org/{z}/{x}/{y}.png", None)
    (inline,) = parse(page).inline
    digest = base64.b64encode(hashlib.sha256(inline.encode()).digest()).decode()
    assert f"script-src 'self' 'sha256-{digest}';" in csp
    assert "img-src 'self' blob: data: https://*.tile.example.org;" in csp
    assert _tile_origin(None) == ""
    assert _tile_origin("https://tile.openstreetmap.org/{z}/{x}/{y}.png") == (
        " https://tile.openstreetmap.org")
    assert _tile_origin("javascript:alert(1)") == ""
