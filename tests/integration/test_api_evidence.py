"""Evidence images through the API (issue 28 item 1), with real processes: simulated drives
(the demo's world with planted additions and removals) uploaded over tus to a real ``hdmap
serve`` (uvicorn), perceived and mapped by a real Celery worker (the simulator's oracle as
the perception plug-in; rendered frames, so the images are real pixels), then read back:
``GET /v1/changes/{id}/evidence`` lists sightings for an add and missed views for a delete,
each image decodes as JPEG (crops' long side <= 256), carries a strong ETag (sha256) and
answers 304 to it; a device key gets 403 and an unknown change 404."""

from __future__ import annotations

import hashlib
import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from hdmap.client import Uploader
from hdmap.lab.sim.session import SimOptions
from hdmap.lab.sim.truth import map_objects
from hdmap.lab.sim.world import WorldSpec
from hdmap.lab.sim.write import simulate
from hdmap.store.sqlite import SqliteMapStore
from tests.integration.stack import Stack, stack

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    root = tmp_path_factory.mktemp("evidence")
    sim_dir, data = root / "sim", root / "service"
    # the demo's world (2 x 2 blocks, 4 planted additions and removals), six drives at 5 fps
    # (what the demo test finds an add and a delete in); rendered at 320 x 180 to keep it short
    res = simulate(sim_dir, SimOptions(sessions=6, seed=1, fps=5.0, duration_s=45.0,
                                       width=320, height=180, train_every=0),
                   WorldSpec(n_avenues=2, n_streets=2, n_added=4, n_removed=4, seed=1))
    data.mkdir()
    SqliteMapStore(data / "map.sqlite").import_objects(
        map_objects(sim_dir / "truth" / "hdmap_before.geojson"))
    # these 5 fps drives of tiny 320 x 180 JPEGs are small bundles: at the default budget
    # (5 % of the bundle) the evidence would be shrunk; the sizes asserted here are the
    # unbudgeted ones (the budget's own steps: tests/unit/test_evidence_budget.py)
    env = {"HDMAP_PERCEPTION": "hdmap.lab.demo:oracle_perception",
           "HDMAP_SIM_DIR": str(sim_dir), "HDMAP_DELETE_RULE": "evidence",
           "HDMAP_EVIDENCE_MAX_SHARE": "1"}
    with pytest.MonkeyPatch.context() as mp, stack(data, env) as s:
        mp.setenv("HDMAP_CLIENT_STATE", str(root / "client-state"))
        up = Uploader(s.url, s.key("device", "sim-phone"))
        jobs = [up.upload(res.bundle(x))["job_id"] for x in res.sessions]
        done = [s.wait_job(j, timeout_s=400) for j in jobs]
        assert [j["state"] for j in done] == ["succeeded"] * len(done), s.logs()
        with s.client("analyst") as c:
            changes = c.get("/collections/changes/items", params={"limit": 1000}).json()
        yield {"stack": s, "changes": changes["features"], "jobs": done, "data": data}


def _change(served: dict[str, Any], action: str) -> dict[str, Any]:
    found = [f for f in served["changes"] if f["properties"]["action"] == action]
    assert found, f"no {action} among {[f['properties']['action'] for f in served['changes']]}"
    return found[0]


def _evidence(s: Stack, change: dict[str, Any]) -> dict[str, Any]:
    with s.client("analyst") as c:
        r = c.get(f"/changes/{change['id']}/evidence")
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/json"
    doc: dict[str, Any] = r.json()
    return doc


def _jpeg(s: Stack, url: str) -> tuple[np.ndarray, Any]:
    with s.client("analyst") as c:
        r = c.get(url.removeprefix("/v1"))
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/jpeg"
    assert r.content[:3] == b"\xff\xd8\xff"
    img = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None
    return img, r


def test_an_add_lists_its_sightings_with_crops_and_keyframes(served: dict[str, Any]) -> None:
    s, add = served["stack"], _change(served, "add")
    doc = _evidence(s, add)
    assert doc["change_id"] == int(add["id"]) and doc["action"] == "add"
    assert doc["object_id"] == add["properties"]["object_id"]
    assert doc["cls"] == add["properties"]["class"]
    kinds = {i["kind"] for i in doc["items"]}
    assert kinds == {"sighting", "keyframe"}
    sessions = {i["session_id"] for i in doc["items"]}
    assert len(sessions) >= 3  # an add needs more than two sessions (adding_threshold)
    assert sessions <= set(add["properties"]["evidence"]["sessions"]) | {
        add["properties"]["session_id"]}
    for item in doc["items"]:
        assert item["why"] is None and 0 < item["confidence"] <= 1
        assert 0 < item["range_m"] <= 40 and item["t_ns"] > 10**18
        img, _ = _jpeg(s, item["url"])
        assert (img.shape[1], img.shape[0]) == (item["width"], item["height"])
        if item["kind"] == "sighting":
            assert max(img.shape[:2]) <= 256
        else:  # the keyframe, downscaled to the default 256 (these frames are 320 x 180)
            assert img.shape[:2] == (144, 256)
            u0, v0, u1, v1 = item["box"]  # the detection's box in its pixels
            assert 0 <= u0 < u1 <= 256 + 1 and 0 <= v0 < v1 <= 144 + 1


def test_a_delete_lists_the_views_that_missed_it_and_why(served: dict[str, Any]) -> None:
    s, gone = served["stack"], _change(served, "delete")
    doc = _evidence(s, gone)
    assert doc["action"] == "delete" and doc["items"]
    for item in doc["items"]:
        assert item["kind"] == "missed_view" and item["confidence"] is None
        assert set(item["why"]) == {"in_range", "in_view", "occluded"}
        img, _ = _jpeg(s, item["url"])
        assert (img.shape[1], img.shape[0]) == (item["width"], item["height"])
    # the passes that counted: most were in range, in view and not hidden
    counted = [i for i in doc["items"] if i["why"]["in_view"] and i["why"]["in_range"]
               and not i["why"]["occluded"]]
    assert len(counted) >= len(doc["items"]) / 2


def test_images_have_a_strong_etag_and_answer_304(served: dict[str, Any]) -> None:
    s = served["stack"]
    item = _evidence(s, _change(served, "add"))["items"][0]
    _, r = _jpeg(s, item["url"])
    assert r.headers["etag"] == '"' + hashlib.sha256(r.content).hexdigest() + '"'
    assert r.headers["cache-control"] == "private, max-age=86400"
    with s.client("analyst") as c:
        again = c.get(item["url"].removeprefix("/v1"),
                      headers={"If-None-Match": r.headers["etag"]})
        other = c.get(item["url"].removeprefix("/v1"), headers={"If-None-Match": '"0"'})
    assert again.status_code == 304 and again.content == b""
    assert again.headers["etag"] == r.headers["etag"]
    assert other.status_code == 200 and other.content == r.content


def test_devices_are_refused_and_unknown_ids_are_404(served: dict[str, Any]) -> None:
    s = served["stack"]
    add = _change(served, "add")
    url = _evidence(s, add)["items"][0]["url"].removeprefix("/v1")
    with s.client("device", "sim-phone") as c:
        for path in (f"/changes/{add['id']}/evidence", url):
            r = c.get(path)
            assert r.status_code == 403, path
            assert r.headers["content-type"] == "application/problem+json"
    with s.client("analyst") as c:
        r = c.get("/changes/987654321/evidence")
        assert r.status_code == 404 and r.json()["code"] == "change.not_found"
        assert r.headers["content-type"] == "application/problem+json"
        for bad in ("/evidence/nosuch.crop-1.jpg", "/evidence/x.jpg",
                    "/evidence/" + url.rsplit("/", 1)[1].replace(".jpg", "9.jpg")):
            r = c.get(bad)
            assert r.status_code == 404 and r.json()["code"] == "evidence.not_found", bad
        r = c.get("/evidence/..%2F..%2Fmap.jpg")  # a slash is no key: not even this route
        assert r.status_code == 404 and r.json()["code"] == "route.not_found"


def test_the_job_counts_its_evidence_bytes(served: dict[str, Any]) -> None:
    for job in served["jobs"]:
        stored = sum(p.stat().st_size for p in (
            served["data"] / "blobs" / "evidence" / job["session_id"]).iterdir()
            if p.name != "misses.json" and not p.name.startswith("miss-"))
        assert job["counts"]["evidence_bytes"] == stored > 0


def test_the_reaper_removes_evidence_past_its_days(served: dict[str, Any],
                                                   tmp_path: Path) -> None:
    from hdmap.config import load_settings
    from hdmap.service.context import AppContext
    from hdmap.service.evidence import reap_evidence
    from hdmap.service.reaper import reap_once

    src = served["data"] / "blobs" / "evidence"
    kept, gone = served["jobs"][0]["session_id"], served["jobs"][1]["session_id"]
    for sid in (kept, gone):
        shutil.copytree(src / sid, tmp_path / "blobs" / "evidence" / sid)
    ctx = AppContext(load_settings(data_dir=tmp_path, evidence_days=1.0))
    assert reap_evidence(ctx) == 0  # fresh: kept
    n = len(list((tmp_path / "blobs" / "evidence" / gone).iterdir()))
    old = time.time() - 2 * 86400  # one session's evidence two days old
    for p in (tmp_path / "blobs" / "evidence" / gone).iterdir():
        os.utime(p, (old, old))
    assert reap_once(ctx, evidence_now=True)["evidence_removed"] == n
    assert not (tmp_path / "blobs" / "evidence" / gone).exists()
    assert (tmp_path / "blobs" / "evidence" / kept / "index.json").exists()
    assert reap_once(ctx, evidence_now=True)["evidence_removed"] == 0
