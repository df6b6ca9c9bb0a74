"""The viewer served by a real ``hdmap serve`` (uvicorn) process on the embedded default
(SQLite map and service tables), in headless Chromium: the key typed once and kept, the three
collections read through the API (following rel=next), each layer drawing exactly the features
the API returned, problems shown, and (once the review API exists) a proposal accepted.

The map is the store tests' scene (tests/integration/history_scene: 40 surveyed posts, eight
sessions, adds, deletes and a move) applied through the store itself; the sessions are rows
in the service's sessions table."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from collections.abc import Iterator
from datetime import datetime
from pathlib import Path
from typing import Any

import httpx
import pytest
from pyproj import Geod

from tests.browser.conftest import PageLog

pytest.importorskip("hdmap.api.app", reason="the API is not built yet")
pytest.importorskip("hdmap.cli.service", reason="hdmap serve is not built yet")
pytest.importorskip("hdmap.api.routes.features", reason="the collections are not built yet")

from sqlalchemy import insert

import hdmap.viewer
from hdmap.service.context import AppContext
from hdmap.store.schema import JobRow, SessionRow
from tests.browser.served import Served, dom_ids, drawable, enter_key, serve
from tests.integration import history_scene, scene

needs_review = pytest.mark.skipif(importlib.util.find_spec("hdmap.api.routes.review") is None,
                                  reason="the review API is not built yet")


def _add_sessions(ctx: AppContext) -> None:
    """Three drives along the scene's street in the service's sessions table (trajectory
    [lon, lat, h, t_ns]); the first with its job."""
    now = datetime.now().astimezone()
    with ctx.engine.begin() as c:
        c.execute(insert(JobRow.__table__).values(
            job_id="job-1", session_id="drive-1", device_id="dev-a", state="succeeded",
            progress=1.0, attempts=1, timings={}, counts={}, created_at=now, updated_at=now))
        for i, sid in enumerate(("drive-1", "drive-2", "drive-3")):
            t0 = 1_780_000_000 * 10**9 + i * 3600 * 10**9
            track = [[p[1], p[0], p[2], t0 + e * 10**8]
                     for e in range(-20, 420, 20) for p in [scene.llh(e, 1.5 * i - 1.5)]]
            c.execute(insert(SessionRow.__table__).values(
                session_id=sid, device_id=f"dev-{i}", bundle_key=f"bundles/{sid}.zip",
                sha256="0" * 64, bytes=1, job_id="job-1" if i == 0 else None,
                t_start_ns=track[0][3], t_end_ns=track[-1][3], trajectory=track,
                created_at=now))


@pytest.fixture(scope="module")
def served() -> Iterator[Served]:
    def setup(ctx: AppContext) -> None:
        store = ctx.map_store
        store.import_objects(scene.survey())
        for ev in history_scene.sessions():
            store.apply(ev, scene.region(), history_scene.PARAMS)
        _add_sessions(ctx)

    with serve(setup) as s:
        yield s


def test_served_page_draws_exactly_what_the_api_returned(
        served: Served, page_and_log: tuple[Any, PageLog], artifacts: Path) -> None:
    page, log = page_and_log
    r = httpx.get(served.base + "/viewer", timeout=10)
    assert r.status_code == 200 and "script-src 'self'" in r.headers["content-security-policy"]
    js = httpx.get(served.base + "/viewer/static/leaflet/leaflet.js", timeout=10)
    assert js.status_code == 200 and js.headers["content-type"].startswith("text/javascript")
    assert js.content == (Path(hdmap.viewer.__file__).parent / "static/leaflet/leaflet.js"
                          ).read_bytes()
    for path in ("render.py", "../render.py", "%2e%2e/render.py", "viewer.html"):
        bad = httpx.get(served.base + "/viewer/static/" + path, timeout=10)
        assert bad.status_code == 404 and bad.json()["code"] in (
            "viewer.no_such_file", "route.not_found"), (path, bad.text)
    # a small page size, so that the page must follow rel=next to get everything
    page.goto(served.base + "/viewer?limit=7")
    page.evaluate("window.hdmapViewer.ready")
    assert page.locator("#status").inner_text() == "enter an API key to load the map"
    enter_key(page, served.keys["analyst"])
    objects, changes = served.features("objects"), served.features("changes")
    sessions = served.features("sessions")
    assert len(objects) == 41 and {c["properties"]["action"] for c in changes} == {
        "add", "delete", "move"} and len(sessions) == 3
    assert dom_ids(page, "objects") == drawable(objects)
    assert dom_ids(page, "changes") == drawable(changes)
    assert dom_ids(page, "sessions") == drawable(sessions)
    counts = page.evaluate("window.hdmapViewer.counts()")
    assert counts["objects"] == len(objects) and counts["changes"] == len(changes)
    for action in ("add", "delete", "move"):
        assert counts["byAction"][action] == sum(
            c["properties"]["action"] == action for c in changes)
    pages = [u for u in log.requests if "/collections/objects/items" in u]
    assert len(pages) == -(-len(objects) // 7)  # ceil: every page, each once
    assert all(u.startswith(served.base) for u in log.requests)
    assert "role analyst" in page.locator("#whoami").inner_text()
    page.screenshot(path=str(artifacts / "viewer-served.png"))
    assert log.errors == []


def test_the_key_is_kept_and_a_class_filter_and_a_click_work(
        served: Served, page_and_log: tuple[Any, PageLog]) -> None:
    page, log = page_and_log
    page.goto(served.base + "/viewer")
    enter_key(page, served.keys["analyst"])
    page.reload()  # the key is in localStorage: the page loads the map by itself
    page.evaluate("window.hdmapViewer.ready")
    objects = served.features("objects")
    assert dom_ids(page, "objects") == drawable(objects)
    page.locator('input[data-filter="class"][value="cone"]').uncheck()
    assert dom_ids(page, "objects") == drawable(
        [f for f in objects if f["properties"]["class"] != "cone"])
    page.locator('input[data-filter="class"][value="cone"]').check()
    moved = next(c for c in served.features("changes") if c["properties"]["action"] == "move")
    oid = moved["properties"]["object_id"]
    page.locator(f'[data-layer="objects"][data-id="{oid}"]').click()
    text = page.locator(f'#evidence[data-kind="object"][data-id="{oid}"]').inner_text()
    obj = next(f for f in objects if f["id"] == oid)["properties"]
    assert f"support\t{obj['support']}" in text and f"misses\t{obj['misses']}" in text
    assert obj["first_seen"] in text and obj["last_seen"] in text
    page.locator(f'#details a[data-link-layer="changes"][data-link-id="{moved["id"]}"]').click()
    change = page.locator(f'#evidence[data-kind="change"][data-id="{moved["id"]}"]').inner_text()
    b, a = moved["properties"]["before"], moved["properties"]["after"]
    dist_m = Geod(ellps="WGS84").inv(b["lon"], b["lat"], a["lon"], a["lat"])[2]
    shown = re.search(r"moved\t([\d.]+) m", change)
    assert shown is not None and "action\tmove" in change
    assert float(shown.group(1)) == pytest.approx(dist_m, rel=0.005)  # the page's haversine
    assert log.errors_but_no_evidence() == []


def test_a_session_in_the_address_is_selected_and_in_view(
        served: Served, page_and_log: tuple[Any, PageLog]) -> None:
    """/viewer?session=ID, the collector's link under a finished job: that trajectory is
    selected (its details shown) and the map is fitted to it; an unknown id says so."""
    page, log = page_and_log
    page.goto(served.base + "/viewer")
    enter_key(page, served.keys["analyst"])
    sid = served.features("sessions")[1]["id"]
    page.goto(served.base + f"/viewer?session={sid}")
    page.evaluate("window.hdmapViewer.ready")
    page.locator(f'#evidence[data-kind="session"][data-id="{sid}"]').wait_for(timeout=20_000)
    line = next(f for f in served.features("sessions") if f["id"] == sid)
    lons = [c[0] for c in line["geometry"]["coordinates"]]
    lats = [c[1] for c in line["geometry"]["coordinates"]]
    view = page.evaluate("(() => { const b = window.hdmapViewer.map.getBounds(); return "
                         "[b.getWest(), b.getSouth(), b.getEast(), b.getNorth()]; })()")
    assert view[0] <= min(lons) and view[2] >= max(lons)
    assert view[1] <= min(lats) and view[3] >= max(lats)
    page.goto(served.base + "/viewer?session=no-such-drive")
    page.evaluate("window.hdmapViewer.ready")
    page.wait_for_function("() => document.getElementById('status').textContent"
                           ".includes('no-such-drive is not on this map')", timeout=20_000)
    assert log.errors_but_no_evidence() == []


def test_a_wrong_key_and_a_device_key_show_the_problem(
        served: Served, page_and_log: tuple[Any, PageLog]) -> None:
    page, log = page_and_log
    page.goto(served.base + "/viewer")
    enter_key(page, "hdm_nope_nope")
    assert "401 auth.invalid_key" in page.locator("#status").inner_text()
    enter_key(page, served.keys["device"])
    assert "403 auth.forbidden" in page.locator("#status").inner_text()
    assert "role device" in page.locator("#whoami").inner_text()
    # the browser logs each refused request; nothing else may be logged
    assert all("status of 401" in e or "status of 403" in e for e in log.errors), log.errors


def _pending(served: Served, action: str) -> list[dict[str, Any]]:
    return [c for c in served.features("changes") if c["properties"]["action"] == action
            and c["properties"]["review_state"] == "pending"]


def _proposal(served: Served, pid: int) -> dict[str, Any]:
    r = httpx.get(f"{served.base}/v1/review/proposals/{pid}", timeout=10,
                  headers={"Authorization": f"Bearer {served.keys['admin']}"})
    assert r.status_code == 200, r.text
    doc: dict[str, Any] = r.json()
    return doc


def open_change(page: Any, change_id: str) -> None:
    page.evaluate("id => window.hdmapViewer.select('changes', id)", change_id)
    page.wait_for_function("() => { const b = document.getElementById('review-proposal'); "
                           "return b !== null && !b.textContent.includes('reading'); }")


@needs_review
def test_accept_and_reject_go_through_the_review_api(
        served: Served, page_and_log: tuple[Any, PageLog], artifacts: Path) -> None:
    page, log = page_and_log
    deletes = _pending(served, "delete")
    assert len(deletes) == 2  # post-03 and post-17 wait for a reviewer
    first, second = deletes
    pid = first["properties"]["proposal_id"]
    page.goto(served.base + "/viewer")
    enter_key(page, served.keys["admin"])
    assert "role admin" in page.locator("#whoami").inner_text()
    open_change(page, first["id"])
    assert f"Proposal {pid}: pending" in page.locator("#review-proposal").inner_text()
    page.fill("#review-comment", "gone: checked on site")
    page.click("#review-accept")
    page.wait_for_selector("#review-result[data-state]")
    assert page.locator("#review-result").get_attribute("data-state") == "accepted"
    assert f"proposal {pid} is now accepted" in page.locator("#review-result").inner_text()
    doc = _proposal(served, pid)  # the API's own record of it
    assert doc["state"] == "accepted"
    assert doc["decisions"][-1]["comment"] == "gone: checked on site"
    assert doc["decisions"][-1]["action"] == "accept"
    # the page reloads the layers after showing the result (asynchronously: wait for it,
    # up to 10 s): the change then reads accepted, no buttons left
    page.wait_for_function("document.querySelector('#review-state')?.innerText === 'accepted'",
                           timeout=10_000)
    assert page.locator("#review-state").inner_text() == "accepted"
    assert page.locator("#review-accept").count() == 0
    page.screenshot(path=str(artifacts / "viewer-review.png"))

    # two reviewers: the page read version 1, someone else decides first -> 412, shown
    pid2 = second["properties"]["proposal_id"]
    open_change(page, second["id"])
    etag = _proposal(served, pid2)["etag"]
    r = httpx.post(f"{served.base}/v1/review/proposals/{pid2}/reject", json={"comment": "x"},
                   headers={"Authorization": f"Bearer {served.keys['admin']}",
                            "If-Match": etag}, timeout=10)
    assert r.status_code == 200, r.text
    page.click("#review-accept")
    page.wait_for_selector("#review-result[data-status]")
    assert page.locator("#review-result").get_attribute("data-status") == "412"
    assert "412 review.stale" in page.locator("#review-result").inner_text()
    assert _proposal(served, pid2)["state"] == "rejected"  # the other reviewer's decision
    errors = log.errors_but_no_evidence()
    assert all("status of 412" in e for e in errors), errors


@needs_review
def test_an_analyst_sees_the_buttons_and_the_403(
        served: Served, page_and_log: tuple[Any, PageLog]) -> None:
    page, log = page_and_log
    moves = _pending(served, "move")
    assert moves, "the scene's move waits for a reviewer"
    move = moves[0]
    page.goto(served.base + "/viewer")
    enter_key(page, served.keys["analyst"])
    open_change(page, move["id"])
    page.click("#review-reject")
    page.wait_for_selector("#review-result[data-status]")
    assert page.locator("#review-result").get_attribute("data-status") == "403"
    assert "403 auth.forbidden" in page.locator("#review-result").inner_text()
    assert _proposal(served, move["properties"]["proposal_id"])["state"] == "pending"
    errors = log.errors_but_no_evidence()
    assert all("status of 403" in e for e in errors), errors


def test_hdmap_viewer_export_writes_the_service_into_one_offline_file(
        served: Served, page_and_log: tuple[Any, PageLog], tmp_path: Path) -> None:
    page, log = page_and_log
    out = tmp_path / "viewer.html"
    run = subprocess.run([sys.executable, "-m", "hdmap", "viewer", "export", "--api",
                          served.base, "--key", served.keys["analyst"], "--out", str(out)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    objects, changes = served.features("objects"), served.features("changes")
    sessions = served.features("sessions")
    assert f"{len(objects)} objects, {len(changes)} changes, {len(sessions)} sessions" in (
        " ".join(run.stdout.split()))  # rich wraps long lines
    page.goto(out.as_uri())
    page.evaluate("window.hdmapViewer.ready")
    assert dom_ids(page, "objects") == drawable(objects)
    assert dom_ids(page, "changes") == drawable(changes)
    assert dom_ids(page, "sessions") == drawable(sessions)
    assert page.locator("#auth").is_hidden()
    assert all(u.startswith(("file:", "data:")) for u in log.requests)
    assert log.errors == []
    bad = subprocess.run([sys.executable, "-m", "hdmap", "viewer", "export", "--api",
                          served.base, "--key", "hdm_nope_nope", "--out", str(out)],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 1 and "[auth.invalid_key]" in bad.stderr
    assert "Traceback" not in bad.stderr
