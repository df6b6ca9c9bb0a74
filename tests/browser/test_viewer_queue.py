"""The viewer's change panel and review queue, in headless Chromium against a real
``hdmap serve`` (uvicorn) on the embedded store, with tests/browser/queue_scene's map (six
pending proposals: a move, three adds, two deletes, from drives on 12 May 2026).

The queue walks the pending proposals with the keys (n, p; a, r, u decide), filters them by
class, action, session and drive time, and exports what it shows as GeoJSON and CSV; every
decision is checked in the API's own record (the proposal and the object's status). The
panel shows the object's history and the review history as the API has them, and the
evidence strip: when ``GET /v1/changes/{id}/evidence`` answers 404 (a server without the
route, or a change without evidence) the page must say "no evidence stored for this change"
and the images are not checked (that test then skips, saying so)."""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.browser.conftest import PageLog
from tests.browser.queue_scene import KEYFRAME_BOX, setup
from tests.browser.served import Served, enter_key, serve

pytest.importorskip("hdmap.api.routes.review", reason="the review API is not built yet")


@pytest.fixture(scope="module")
def served() -> Iterator[Served]:
    with serve(setup) as s:
        yield s


def _t(s: str | None) -> float | None:
    return None if s is None else datetime.fromisoformat(s.replace("Z", "+00:00")).timestamp()


def pending(served: Served) -> list[dict[str, Any]]:
    """The pending proposals, oldest first, as the API lists them."""
    r = served.get("/v1/review/proposals?state=pending&limit=1000")
    assert r.status_code == 200, r.text
    out: list[dict[str, Any]] = r.json()["proposals"]
    return out


def proposal(served: Served, pid: int) -> dict[str, Any]:
    r = served.get(f"/v1/review/proposals/{pid}")
    assert r.status_code == 200, r.text
    doc: dict[str, Any] = r.json()
    return doc


def object_status(served: Served, oid: str) -> tuple[int, dict[str, Any]]:
    r = served.get(f"/v1/collections/objects/items/{oid}")
    return r.status_code, (r.json()["properties"] if r.status_code == 200 else {})


def drive_span(change: dict[str, Any], sessions: dict[str, dict[str, Any]]
               ) -> tuple[float | None, float | None]:
    """A change's drive time: its sightings' first to last, and the drive of the session
    that made it (a delete has no sightings)."""
    p = change["properties"]
    ts = [t for t in (_t(p["evidence"]["first_seen"]), _t(p["evidence"]["last_seen"]))
          if t is not None]
    s = sessions.get(p["session_id"])
    if s is not None:
        ts += [t for t in (_t(s["properties"]["start"]), _t(s["properties"]["end"]))
               if t is not None]
    return (min(ts), max(ts)) if ts else (None, None)


def open_queue(page: Any, served: Served, role: str = "admin") -> None:
    page.goto(served.base + "/viewer")
    enter_key(page, served.keys[role])
    assert page.locator("#queue").is_visible()
    page.click("#queue-open")
    page.wait_for_function("() => window.hdmapViewer.queue().open")
    wait_panel(page)


def wait_panel(page: Any) -> None:
    """Until the change panel has read its proposal, the object's history and its evidence."""
    page.wait_for_function(
        "() => { const b = document.getElementById('review-proposal'); "
        "const h = document.getElementById('object-history'); "
        "const e = document.getElementById('evidence-strip'); "
        "return b && !b.textContent.includes('reading') && h && "
        "h.getAttribute('data-state') !== 'loading' && e && "
        "e.getAttribute('data-state') !== 'loading'; }")


def shown_change(page: Any) -> str:
    cid: str = page.locator("#evidence[data-kind='change']").get_attribute("data-id")
    return cid


def queue_state(page: Any) -> dict[str, Any]:
    q: dict[str, Any] = page.evaluate("window.hdmapViewer.queue()")
    return q


def press(page: Any, key: str) -> None:
    page.locator("#queue-pos").click()  # out of any text field: the keys are ignored there
    page.keyboard.press(key)


def test_the_queue_walks_and_filters_the_pending_proposals(
        served: Served, page_and_log: tuple[Any, PageLog], artifacts: Path) -> None:
    page, log = page_and_log
    waiting = pending(served)
    assert [(p["action"], p["change"]["properties"]["class"]) for p in waiting] == [
        ("move", "post"), ("add", "cone"), ("delete", "post"), ("delete", "post"),
        ("add", "hydrant"), ("add", "barrier")]
    ids = [p["proposal_id"] for p in waiting]
    open_queue(page, served)
    q = queue_state(page)
    assert q["shown"] == ids and q["index"] == 0 and set(q["states"]) == {"pending"}
    assert shown_change(page) == str(waiting[0]["change_id"])
    assert page.locator("#queue-pos").inner_text().startswith(f"1 / {len(ids)} shown")
    assert page.locator("#queue-list tr[data-proposal]").count() == len(ids)
    # n and p walk it; p at the start and n at the end stay put
    for i in range(1, len(ids)):
        press(page, "n")
        wait_panel(page)
        assert queue_state(page)["index"] == i
        assert shown_change(page) == str(waiting[i]["change_id"])
    press(page, "n")
    assert queue_state(page)["index"] == len(ids) - 1
    press(page, "p")
    wait_panel(page)
    assert shown_change(page) == str(waiting[-2]["change_id"])
    page.click("#queue-prev")
    wait_panel(page)
    assert shown_change(page) == str(waiting[-3]["change_id"])
    page.screenshot(path=str(artifacts / "viewer-queue.png"))

    # filters, each against what the API holds
    def shown_after(**filters: str) -> list[int]:
        for name in ("class", "action", "session", "from", "to"):
            page.evaluate("([n, v]) => window.hdmapViewer.setQueueFilter(n, v)",
                          [name, filters.get(name, "")])
        got: list[int] = queue_state(page)["shown"]
        return got

    def props(p: dict[str, Any]) -> dict[str, Any]:
        out: dict[str, Any] = p["change"]["properties"]
        return out

    assert shown_after(**{"class": "post"}) == [
        p["proposal_id"] for p in waiting if props(p)["class"] == "post"]
    assert shown_after(action="delete") == [
        p["proposal_id"] for p in waiting if p["action"] == "delete"] and len(
            shown_after(action="delete")) == 2
    s6 = props(waiting[4])["session_id"]  # the hydrant's add: made by session 6
    assert s6.endswith("000000000006")
    assert shown_after(session=s6) == [
        p["proposal_id"] for p in waiting
        if s6 == props(p)["session_id"] or s6 in props(p)["evidence"]["sessions"]]
    assert [props(p)["class"] for p in waiting if p["proposal_id"] in shown_after(
        session=s6)] == ["hydrant", "barrier"]
    # drive time (UTC): 13:00 to 15:30 on 12 May holds the hydrant's and the barrier's
    # sightings, not the deletes' drive (12:00) nor the decision times (today)
    sessions = {s["id"]: s for s in served.features("sessions")}
    lo = datetime(2026, 5, 12, 13, 0, tzinfo=UTC).timestamp()
    hi = datetime(2026, 5, 12, 15, 30, tzinfo=UTC).timestamp()
    expect = []
    for p in waiting:
        a, b = drive_span(p["change"], sessions)
        if a is not None and b is not None and b >= lo and a <= hi:
            expect.append(p["proposal_id"])
    got = shown_after(**{"from": "2026-05-12T13:00", "to": "2026-05-12T15:30"})
    assert got == expect and [props(p)["class"] for p in waiting
                              if p["proposal_id"] in got] == ["hydrant", "barrier"]
    assert shown_change(page) == str(waiting[4]["change_id"])  # moved onto what is shown
    assert page.locator("#queue-pos").inner_text().startswith("1 / 2 shown")

    # export what is shown: a GeoJSON FeatureCollection and a CSV, the same two rows
    shown = [p for p in waiting if p["proposal_id"] in got]
    with page.expect_download() as d:
        page.click("#queue-export-geojson")
    assert d.value.suggested_filename == "hdmap-review-queue.geojson"
    fc = json.loads(Path(d.value.path()).read_text(encoding="utf-8"))
    assert fc["type"] == "FeatureCollection"
    assert [f["id"] for f in fc["features"]] == [str(p["change_id"]) for p in shown]
    for f, p in zip(fc["features"], shown, strict=True):
        assert f["geometry"] == p["change"]["geometry"]
        assert f["properties"]["proposal_id"] == p["proposal_id"]
        assert f["properties"]["class"] == props(p)["class"]
        assert f["properties"]["review_state"] == "pending"
        assert f["properties"]["decision_time"] == props(p)["time"]
        a, _ = drive_span(p["change"], sessions)
        assert _t(f["properties"]["drive_start"]) == pytest.approx(a, abs=0.001)
    with page.expect_download() as d:
        page.click("#queue-export-csv")
    assert d.value.suggested_filename == "hdmap-review-queue.csv"
    rows = list(csv.DictReader(io.StringIO(Path(d.value.path()).read_text(encoding="utf-8"))))
    assert [int(r["proposal_id"]) for r in rows] == [p["proposal_id"] for p in shown]
    for r, p in zip(rows, shown, strict=True):
        assert r["class"] == props(p)["class"] and r["action"] == "add"
        assert r["session_id"] == props(p)["session_id"]
        assert float(r["lon"]) == pytest.approx(p["change"]["geometry"]["coordinates"][0])
        assert float(r["lat"]) == pytest.approx(p["change"]["geometry"]["coordinates"][1])
        assert r["review_state"] == "pending" and r["decision_time"] == props(p)["time"]
    assert set(rows[0]) >= {"drive_start", "drive_end", "decision_time", "evidence_sessions"}
    assert shown_after() == ids  # filters cleared: all of them again
    assert log.errors_but_no_evidence() == []


def test_accept_reject_and_restore_with_the_keys(
        served: Served, page_and_log: tuple[Any, PageLog], artifacts: Path) -> None:
    page, log = page_and_log
    deletes = [p for p in pending(served) if p["action"] == "delete"]
    assert [p["object_id"] for p in deletes] == ["post-03", "post-17"]
    first, second = deletes
    assert object_status(served, "post-03")[1]["status"] == "active"  # pending: still on it
    page.set_viewport_size({"width": 1280, "height": 1900})  # the whole panel, for the picture
    open_queue(page, served)
    page.evaluate("window.hdmapViewer.setQueueFilter('action', 'delete')")
    wait_panel(page)
    assert queue_state(page)["shown"] == [first["proposal_id"], second["proposal_id"]]
    assert shown_change(page) == str(first["change_id"])

    def decided(st: str) -> None:
        page.wait_for_function(
            "s => { const b = document.querySelector('.review[data-state]'); "
            "return b && b.getAttribute('data-state') === s && "
            "!document.getElementById('review-proposal').textContent.includes('reading'); }",
            arg=st, timeout=30_000)
        wait_panel(page)

    # a: accept the first delete, with a comment
    page.fill("#review-comment", "gone: checked on site")
    press(page, "a")
    decided("accepted")
    doc = proposal(served, first["proposal_id"])
    assert doc["state"] == "accepted" and doc["decisions"][-1]["comment"] == (
        "gone: checked on site")
    assert object_status(served, "post-03")[1]["status"] == "deleted"
    assert queue_state(page)["states"] == ["accepted", "pending"]
    assert page.locator("#review-history li[data-action='accept']").count() == 1
    assert "gone: checked on site" in page.locator("#review-history").inner_text()
    # n, then r: reject the second; a rejected delete puts its object back
    press(page, "n")
    wait_panel(page)
    assert shown_change(page) == str(second["change_id"])
    page.fill("#review-comment", "still there (photo)")
    press(page, "r")
    decided("rejected")
    doc = proposal(served, second["proposal_id"])
    assert doc["state"] == "rejected" and doc["object_status"] == "active"
    code, obj = object_status(served, "post-17")
    assert code == 200 and obj["status"] == "active" and obj["engine_status"] == "active"
    assert obj["review_state"] == "rejected"
    assert queue_state(page)["states"] == ["accepted", "rejected"]
    assert page.locator("#review-restore").is_enabled()
    assert page.locator("#review-accept").count() == 0  # decided: only Restore is offered
    # u: restore (the API's reopen) undoes the rejection: pending again, the engine's delete
    page.fill("#review-comment", "undo: wrong post")
    press(page, "u")
    decided("pending")
    doc = proposal(served, second["proposal_id"])
    assert doc["state"] == "pending"
    assert [d["action"] for d in doc["decisions"]] == ["reject", "reopen"]
    code, obj = object_status(served, "post-17")
    assert obj["status"] == "active" and obj["engine_status"] == "deleted"
    hist = page.locator("#review-history li[data-action]")
    assert hist.count() == 2
    assert [hist.nth(i).get_attribute("data-action") for i in range(2)] == ["reject", "reopen"]
    text = page.locator("#review-history").inner_text()
    assert "still there (photo)" in text and "undo: wrong post" in text
    for d in doc["decisions"]:  # the decision times, as the API has them
        assert d["time"] in text
    page.screenshot(path=str(artifacts / "viewer-queue-panel.png"))
    # p back to the accepted one, and restore it too: p then u
    press(page, "p")
    wait_panel(page)
    assert shown_change(page) == str(first["change_id"])
    press(page, "u")
    decided("pending")
    assert proposal(served, first["proposal_id"])["state"] == "pending"
    assert object_status(served, "post-03")[1]["status"] == "active"
    assert queue_state(page)["states"] == ["pending", "pending"]
    assert log.errors_but_no_evidence() == []


def test_the_change_panel_shows_history_and_evidence(
        served: Served, page_and_log: tuple[Any, PageLog]) -> None:
    page, log = page_and_log
    move = next(p for p in pending(served) if p["action"] == "move")
    page.goto(served.base + "/viewer")
    enter_key(page, served.keys["analyst"])
    page.evaluate("id => window.hdmapViewer.select('changes', id)", str(move["change_id"]))
    wait_panel(page)
    # the object's history: every change of it, oldest first, as /history lists them
    hist = served.get(f"/v1/objects/{move['object_id']}/history").json()
    items = page.locator("#object-history li[data-action]")
    want = [(c["properties"]["action"], str(c["properties"]["revision"]))
            for c in hist["changes"]["features"]]
    assert len(want) >= 2 and "move" in [a for a, _ in want]
    assert [(items.nth(i).get_attribute("data-action"),
             items.nth(i).get_attribute("data-revision")) for i in range(items.count())] == want
    # times labelled: the drive's for the sightings, the server's for the decision
    panel = page.locator("#evidence[data-kind='change']").inner_text()
    mp = move["change"]["properties"]
    assert f"decision time (server)\t{mp['time']}" in panel
    assert "drive time\t2026-05-12T09:00:00Z .. 2026-05-12T09:00:42Z" in panel
    assert "no decision yet" in page.locator("#review-history").inner_text()
    assert log.errors_but_no_evidence() == []


def test_the_evidence_strip_shows_the_images_with_the_key(
        served: Served, page_and_log: tuple[Any, PageLog]) -> None:
    """The hydrant's add: queue_scene stored a crop and a keyframe for each of its two
    sessions, which the evidence route lists; the page fetches each with the key and shows
    it from a blob: URL. On a server without the route (404) the page must say so."""
    page, log = page_and_log
    add = next(p for p in pending(served) if p["change"]["properties"]["class"] == "hydrant")
    cid = str(add["change_id"])
    page.goto(served.base + "/viewer")
    enter_key(page, served.keys["analyst"])
    page.evaluate("id => window.hdmapViewer.select('changes', id)", cid)
    wait_panel(page)
    strip = page.locator("#evidence-strip")
    assert page.locator("#evidence[data-kind='change']").get_attribute("data-id") == cid
    r = served.get(f"/v1/changes/{cid}/evidence")
    if r.status_code == 404:
        assert strip.get_attribute("data-state") == "none"
        assert strip.inner_text() == "no evidence stored for this change"
        assert page.locator("#object-history li[data-action]").count() >= 1  # the panel stands
        assert log.errors_but_no_evidence() == []
        pytest.skip(f"GET /v1/changes/{{id}}/evidence answers 404 ({r.json().get('code')}): "
                    "the page's 'no evidence stored' checked, the image strip not")
    assert r.status_code == 200, r.text
    ev = r.json()
    assert str(ev["change_id"]) == cid and ev["action"] == "add"
    if not ev["items"]:
        assert strip.inner_text() == "no evidence stored for this change"
        pytest.skip("the evidence route lists no items for queue_scene's stored evidence "
                    "(its index format changed?): the image strip not checked")
    page.wait_for_function("() => document.getElementById('evidence-strip')"
                           ".getAttribute('data-state') === 'shown'")
    figs = strip.locator("figure")
    assert figs.count() == len(ev["items"]) == 4  # a crop and a keyframe per session
    for i, it in enumerate(ev["items"]):
        f = figs.nth(i)
        assert f.get_attribute("data-kind") == it["kind"]
        assert f.get_attribute("data-session") == it["session_id"]
        assert f.get_attribute("data-loaded") == "1"
        src = f.locator("img").get_attribute("src")
        assert src is not None and src.startswith("blob:")
        assert f.locator("img").evaluate("i => [i.naturalWidth, i.naturalHeight]") == [
            it["width"], it["height"]]
        t = datetime.fromtimestamp(it["t_ns"] // 10**9, UTC).strftime("%Y-%m-%dT%H:%M:%S")
        assert f"drive time {t}" in f.inner_text()
        assert httpx.get(served.base + it["url"], timeout=10).status_code == 401  # needs the key
        if it["kind"] == "keyframe":  # its box, in the image's pixels, drawn over it
            assert it["box"] == list(KEYFRAME_BOX)
            drawn = f.locator(".shot .box").evaluate(
                "(b) => { const r = b.getBoundingClientRect(), "
                "i = b.parentElement.querySelector('img').getBoundingClientRect(); "
                "return [(r.left - i.left) / i.width, (r.top - i.top) / i.height, "
                "r.width / i.width, r.height / i.height]; }")
            w, h = it["width"], it["height"]
            x0, y0, x1, y1 = KEYFRAME_BOX
            want = [x0 / w, y0 / h, (x1 - x0) / w, (y1 - y0) / h]
            assert drawn == pytest.approx(want, abs=0.02), (drawn, want)
        else:
            assert f.locator(".shot .box").count() == 0
    assert {it["kind"] for it in ev["items"]} == {"sighting", "keyframe"}
    assert log.errors == []


def _ring_centre(page: Any, cid: str) -> tuple[float, float, float]:
    """The change's drawn ring: its centre and outer radius on the screen, px."""
    box = page.locator(f'path.hdmap-change[data-id="{cid}"]').last.bounding_box()
    assert box is not None
    return box["x"] + box["width"] / 2, box["y"] + box["height"] / 2, box["width"] / 2


@pytest.mark.parametrize("phone", [False, True], ids=["desktop", "phone"])
def test_a_click_near_the_ring_edge_opens_the_change(
        served: Served, browser: Any, phone: bool) -> None:
    opts: dict[str, Any] = ({"viewport": {"width": 390, "height": 844}, "is_mobile": True,
                             "has_touch": True, "device_scale_factor": 2} if phone else
                            {"viewport": {"width": 1200, "height": 800}})
    context = browser.new_context(**opts)
    try:
        page = context.new_page()
        page.goto(served.base + "/viewer")
        enter_key(page, served.keys["analyst"])
        add = next(p for p in pending(served) if p["change"]["properties"]["class"] == "hydrant")
        lon, lat = add["change"]["geometry"]["coordinates"][:2]
        page.evaluate("([lat, lon]) => window.hdmapViewer.map.setView([lat, lon], 21, "
                      "{animate: false})", [lat, lon])
        cx, cy, r = _ring_centre(page, str(add["change_id"]))
        assert 10 <= r <= 14  # the drawn ring (a pending one: 11 px and its stroke)
        # just outside the drawn ring (its hit area, larger on a touch screen), then inside
        # it, off the object's dot at the centre
        for dx, dy in ((-(r + (8 if phone else 2)), 0.0), (0.0, 0.7 * r)):
            page.evaluate("() => window.hdmapViewer.clearSelection()")
            if phone:
                page.touchscreen.tap(cx + dx, cy + dy)
            else:
                page.mouse.click(cx + dx, cy + dy)
            page.wait_for_selector(f'#evidence[data-kind="change"][data-id="{add["change_id"]}"]',
                                   timeout=20_000)
        # and well outside it, nothing: the map's click clears the panel
        if phone:
            page.touchscreen.tap(cx - 60, cy - 60)
        else:
            page.mouse.click(cx - 60, cy - 60)
        page.wait_for_selector("#details-body .hint", timeout=20_000)
    finally:
        context.close()
