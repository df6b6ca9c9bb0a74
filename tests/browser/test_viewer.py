"""The map viewer in a real browser (headless Chromium): the standalone file from file://.

What is drawn is counted twice: from the DOM (SVG paths carry data-layer and data-id) and from
the page's own window.hdmapViewer.counts(); both must equal what the fixture holds.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import pytest

from hdmap.viewer import render_standalone
from tests.browser.conftest import PageLog
from tests.browser.fixtures import changes_fc, objects_fc, sessions_fc


def dom_ids(page: Any, layer: str) -> set[str]:
    ids: list[str] = page.eval_on_selector_all(
        f'[data-layer="{layer}"]', "els => els.map(e => e.getAttribute('data-id'))")
    return set(ids)


def fc_ids(fc: dict[str, Any], keep: Any = lambda f: True) -> set[str]:
    return {str(f["id"]) for f in fc["features"] if keep(f)}


@pytest.fixture
def standalone(tmp_path: Path, page_and_log: tuple[Any, PageLog]) -> tuple[Any, PageLog]:
    page, log = page_and_log
    html = render_standalone(objects_fc(), changes_fc(), sessions_fc(), title="Calgary test map")
    path = tmp_path / "viewer.html"
    path.write_text(html, encoding="utf-8")
    page.goto(path.as_uri())
    page.wait_for_function("window.hdmapViewer !== undefined")
    page.evaluate("window.hdmapViewer.ready")
    return page, log


def test_standalone_loads_offline_and_draws_every_layer(
        standalone: tuple[Any, PageLog], artifacts: Path) -> None:
    page, log = standalone
    objects, changes, sessions = objects_fc(), changes_fc(), sessions_fc()
    assert dom_ids(page, "objects") == fc_ids(objects)
    assert dom_ids(page, "changes") == fc_ids(changes)
    assert dom_ids(page, "sessions") == fc_ids(sessions)
    # kept: active, seen by a session, and no change about it -> obj-1 and obj-6
    assert dom_ids(page, "kept") == {"obj-1", "obj-6"}
    counts = page.evaluate("window.hdmapViewer.counts()")
    assert counts["objects"] == 6 and counts["changes"] == 4 and counts["sessions"] == 2
    assert counts["byAction"] == {"add": 2, "delete": 1, "move": 1, "keep": 2}
    # the move is drawn as its line, its old position, its ring and the ring's hit area
    assert page.locator('[data-layer="changes"][data-id="3"]').count() == 4
    assert page.locator('path.hdmap-change-hit[data-layer="changes"]').count() == 4
    assert page.locator('[data-layer="objects"][data-status="deleted"]').count() == 1
    assert page.title() == "Calgary test map"
    page.screenshot(path=str(artifacts / "viewer-standalone.png"))
    assert log.errors == []
    outside = [u for u in log.requests if not u.startswith(("file:", "data:"))]
    assert outside == []


def test_class_filter_changes_what_is_drawn(standalone: tuple[Any, PageLog]) -> None:
    page, log = standalone
    page.locator('input[data-filter="class"][value="post"]').uncheck()
    not_post = fc_ids(objects_fc(), lambda f: f["properties"]["class"] != "post")
    assert dom_ids(page, "objects") == not_post
    assert dom_ids(page, "changes") == fc_ids(
        changes_fc(), lambda f: f["properties"]["class"] != "post")
    assert page.evaluate("window.hdmapViewer.counts().objects") == len(not_post) == 4
    assert page.locator('[data-count-class="post"]').inner_text() == "0"
    page.locator('input[data-filter="class"][value="post"]').check()
    assert dom_ids(page, "objects") == fc_ids(objects_fc())
    assert log.errors == []


def test_action_filter_hides_one_kind_of_change(standalone: tuple[Any, PageLog]) -> None:
    page, log = standalone
    page.locator('input[data-filter="action"][value="add"]').uncheck()
    assert dom_ids(page, "changes") == {"2", "3"}
    page.locator('input[data-filter="action"][value="keep"]').uncheck()
    assert dom_ids(page, "kept") == set()
    assert dom_ids(page, "objects") == fc_ids(objects_fc())  # the map itself stays
    page.locator('input[data-filter="action"][value="add"]').check()
    # review states: only what waits for a reviewer
    for other in ("accepted", "auto_applied", "rejected"):
        page.locator(f'input[data-filter="review"][value="{other}"]').uncheck()
    assert dom_ids(page, "changes") == fc_ids(
        changes_fc(), lambda f: f["properties"]["review_state"] == "pending") == {"1"}
    assert log.errors == []


def test_time_slider_keeps_what_overlaps_the_window(standalone: tuple[Any, PageLog]) -> None:
    page, log = standalone
    # the drives span 2026-04-01T09:00Z .. 2026-05-02T10:00:30Z (halfway is mid-April); the
    # changes' decision times (December, the server's clock) are not on the slider
    def slide(which: str, value: int) -> None:
        page.evaluate("""([id, v]) => { const s = document.getElementById(id);
            s.value = String(v); s.dispatchEvent(new Event('input')); }""", [which, value])

    slide("t-from", 500)
    assert page.locator("#t-from-label").inner_text().startswith("2026-04-16T")
    assert dom_ids(page, "objects") == fc_ids(objects_fc()) - {"obj-4"}  # last seen 1 April
    assert dom_ids(page, "changes") == fc_ids(changes_fc())  # all seen in May
    assert dom_ids(page, "sessions") == {"s1", "s2"}
    slide("t-from", 0)
    slide("t-to", 400)  # up to 13 April: only April's object and the never-seen one
    assert page.locator("#t-to-label").inner_text().startswith("2026-04-13T")
    assert dom_ids(page, "objects") == {"obj-2", "obj-4"}
    assert dom_ids(page, "changes") == set()
    assert dom_ids(page, "sessions") == set()
    # exact bounds through the page's API
    page.evaluate("window.hdmapViewer.setTimeRange('2026-05-01T00:00:00Z', "
                  "'2026-05-01T23:59:59Z')")
    assert dom_ids(page, "sessions") == {"s1"}
    assert dom_ids(page, "changes") == {"1"}
    assert dom_ids(page, "objects") == {"obj-1", "obj-2", "obj-3"}
    slide("t-from", 0)
    slide("t-to", 1000)
    assert page.locator("#t-to-label").inner_text() == "2026-05-02T10:00:30Z"  # s2's end
    # the day the server applied them holds no drive: nothing, not empty change rings
    page.evaluate("window.hdmapViewer.setTimeRange('2026-12-12T00:00:00Z', null)")
    assert dom_ids(page, "changes") == set() and dom_ids(page, "sessions") == set()
    # the delete (no sightings) goes with the drive of the session that made it, s2
    page.evaluate("window.hdmapViewer.setTimeRange('2026-05-02T00:00:00Z', "
                  "'2026-05-02T23:59:59Z')")
    assert dom_ids(page, "changes") == {"2", "3", "4"} and dom_ids(page, "sessions") == {"s2"}
    assert log.errors == []


def test_clicking_an_object_shows_its_evidence(
        standalone: tuple[Any, PageLog], artifacts: Path) -> None:
    page, log = standalone
    page.locator('[data-layer="objects"][data-id="obj-3"]').click()
    panel = page.locator('#evidence[data-kind="object"][data-id="obj-3"]')
    text = panel.inner_text()
    for expected in ("post", "phone", "2026-05-01T10:00:20Z", "2026-05-01T10:00:21Z",
                     "pending", "s1", "s2", "3 detections, 2 frames"):
        assert expected in text
    rows = dict(re.findall(r"^(support|misses)\t(\S+)$", text, flags=re.MULTILINE))
    assert rows == {"support": "3", "misses": "1"}
    assert page.locator('[data-layer="evidence"][data-kind="detection"]').count() == 3
    assert page.locator('[data-layer="evidence"][data-kind="frame"]').count() == 2
    # the session that saw it is drawn orange, the one that missed it red
    strokes = page.eval_on_selector_all(
        '[data-layer="sessions"]', "els => els.map(e => [e.getAttribute('data-id'), "
        "e.getAttribute('stroke')])")
    assert dict(strokes) == {"s1": "#ff7f00", "s2": "#d73027"}
    # its change is listed; following the link shows the change's evidence
    page.locator('#details a[data-link-layer="changes"][data-link-id="1"]').click()
    change = page.locator('#evidence[data-kind="change"][data-id="1"]').inner_text()
    assert "add" in change and "0.800" in change and "11" in change
    assert page.locator("#review-accept").count() == 0  # no review buttons offline
    page.screenshot(path=str(artifacts / "viewer-evidence.png"))
    assert log.errors == []


def test_clicking_a_change_ring_shows_the_move(standalone: tuple[Any, PageLog]) -> None:
    page, log = standalone
    ring = page.locator('path[data-layer="changes"][data-id="3"]').last
    box = ring.bounding_box()
    assert box is not None
    ring.click(position={"x": box["width"] * 0.15, "y": box["height"] / 2})
    text = page.locator('#evidence[data-kind="change"][data-id="3"]').inner_text()
    assert "move" in text and "obj-5" in text and "accepted" in text
    # the two clocks, labelled: the drive's (the sightings 10:00:09-10 within s2's drive
    # 10:00:00-10:00:30) and the server's decision
    assert "drive time\t2026-05-02T10:00:00Z .. 2026-05-02T10:00:30Z" in text
    assert "decision time (server)\t2026-12-12T10:06:00Z" in text
    found = re.search(r"moved\t([\d.]+) m", text)
    assert found is not None
    moved = float(found.group(1))
    # before (78, 7) m and after (80, 9) m in the fixture's local metres
    lat = 51.0447
    m_per_deg_lon = math.pi / 180 * 6371008.8 * math.cos(math.radians(lat))
    m_per_deg_lat = math.pi / 180 * 6371008.8
    dx = 2 / 70_000.0 * m_per_deg_lon
    dy = 2 / 111_200.0 * m_per_deg_lat
    assert moved == pytest.approx(math.hypot(dx, dy), abs=0.01)
    assert log.errors == []


def test_hostile_text_stays_text(tmp_path: Path, page_and_log: tuple[Any, PageLog]) -> None:
    page, log = page_and_log
    objects = objects_fc()
    evil = "</script><img src=x onerror=window.pwned=1>"
    objects["features"][0]["properties"]["class"] = evil
    path = tmp_path / "evil.html"
    path.write_text(render_standalone(objects, None, None, title=evil), encoding="utf-8")
    page.goto(path.as_uri())
    page.evaluate("window.hdmapViewer.ready")
    assert page.title() == evil
    assert page.evaluate("window.pwned === undefined")
    assert page.locator("img[src=x]").count() == 0
    page.locator('[data-layer="objects"][data-id="obj-1"]').click()
    assert evil in page.locator("#evidence").inner_text()
    page.locator('[data-layer="objects"][data-id="obj-1"]').hover()  # its tooltip
    assert evil in page.locator(".leaflet-tooltip").inner_text()
    assert page.evaluate("window.pwned === undefined")
    assert page.locator("img[src=x]").count() == 0
    assert log.errors == []


def test_embedded_data_round_trips() -> None:
    html = render_standalone(objects_fc(), changes_fc(), sessions_fc())
    m = re.search(r"window\.HDMAP_VIEWER_CONFIG = (.*?);</script>", html)
    assert m is not None
    config = json.loads(m.group(1))
    assert config["mode"] == "standalone" and config["tileUrl"] is None
    assert config["data"] == {"objects": objects_fc(), "changes": changes_fc(),
                              "sessions": sessions_fc()}
    assert "<script src=" not in html and "<link rel=\"stylesheet\"" not in html


def test_a_basemap_is_optional_and_read_from_the_tile_url(
        tmp_path: Path, page_and_log: tuple[Any, PageLog]) -> None:
    page, log = page_and_log
    png = (Path(__file__).resolve().parents[2] / "src/hdmap/viewer/static/leaflet/images/"
           "layers.png").read_bytes()
    served: list[str] = []

    def tile(route: Any) -> None:
        served.append(route.request.url)
        route.fulfill(status=200, content_type="image/png", body=png)

    page.route("https://tiles.example.test/**", tile)
    path = tmp_path / "tiles.html"
    path.write_text(render_standalone(
        objects_fc(), None, None, tile_url="https://tiles.example.test/{z}/{x}/{y}.png",
        tile_attribution="test tiles"), encoding="utf-8")
    page.goto(path.as_uri())
    page.evaluate("window.hdmapViewer.ready")
    page.wait_for_selector("img.leaflet-tile-loaded")
    assert served and all(re.fullmatch(r"https://tiles\.example\.test/\d+/\d+/\d+\.png", u)
                          for u in served)
    assert "test tiles" in page.locator(".leaflet-control-attribution").inner_text()
    assert log.errors == []


def test_a_delete_shows_the_sessions_that_missed_its_object(
        standalone: tuple[Any, PageLog]) -> None:
    page, log = standalone
    page.evaluate("window.hdmapViewer.select('changes', '2')")  # the delete of obj-4
    text = page.locator('#evidence[data-kind="change"][data-id="2"]').inner_text()
    assert re.search(r"object missed by\t\ns1\ns2\n", text), text
    strokes = dict(page.eval_on_selector_all(
        '[data-layer="sessions"]', "els => els.map(e => [e.getAttribute('data-id'), "
        "e.getAttribute('stroke')])"))
    # a delete's evidence is the sessions that missed it: both red, none orange
    assert strokes == {"s1": "#d73027", "s2": "#d73027"}
    assert log.errors == []
