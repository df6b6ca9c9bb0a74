"""The review state machine (docs/api.md "Review") through a real ``hdmap serve`` over
PostGIS: each transition's effect on ``objects``, ``changes``, ``/diff`` and the review
listing, and the engine's feedback (the next session's apply, missing the object as the
eight before did, does not propose the rejected delete again; a rejected add stays off)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from tests.integration import history_scene, scene
from tests.integration.api_server import Server, serve

KEPT, GONE = sorted(scene.REMOVED)  # a reviewer rejects KEPT's delete, accepts GONE's


@pytest.fixture(scope="module")
def server(pg_url: str) -> Iterator[Server]:
    with serve(pg_url) as s:
        yield s


def _decide(s: Server, proposal: dict[str, Any], action: str) -> dict[str, Any]:
    path = f"/v1/review/proposals/{proposal['proposal_id']}"
    tag = s.get(path).headers["etag"]
    r = httpx.post(s.base + f"{path}/{action}", json={"comment": f"{action}: checked"},
                   headers={"Authorization": f"Bearer {s.keys['admin']}", "If-Match": tag},
                   timeout=30)
    assert r.status_code == 200, r.text
    doc: dict[str, Any] = r.json()
    return doc


def _proposals(s: Server, object_id: str, **params: Any) -> list[dict[str, Any]]:
    return [p for p in s.json("/v1/review/proposals", limit=1000, **params)["proposals"]
            if p["object_id"] == object_id]


def _objects(s: Server) -> dict[str, dict[str, Any]]:
    doc = s.json("/v1/collections/objects/items", limit=10000)
    assert doc["numberMatched"] == len(doc["features"])
    return {f["id"]: f["properties"] for f in doc["features"]}


def _diff(s: Server) -> dict[str, str]:
    return {f["id"]: f["properties"]["action"] for f in s.json("/v1/diff")["features"]}


def test_each_transition_through_the_api_and_the_replay_after_it(server: Server) -> None:
    (d_kept,) = _proposals(server, KEPT, state="pending")
    (d_gone,) = _proposals(server, GONE, state="pending")
    (add,) = [p for p in server.json("/v1/review/proposals", state="auto_applied")["proposals"]
              if p["action"] == "add"]
    cone = add["object_id"]
    before = _objects(server)
    assert before[KEPT]["status"] == "active" and before[KEPT]["engine_status"] == "deleted"
    assert before[KEPT]["review_state"] == "pending" and before[cone]["status"] == "active"
    assert _diff(server)[KEPT] == "delete" and _diff(server)[cone] == "create"

    # pending -> rejected (a delete): the object is back, everywhere
    doc = _decide(server, d_kept, "reject")
    assert doc["state"] == "rejected" and doc["object_status"] == "active"
    assert doc["decided_by"] == doc["decisions"][-1]["reviewer"] != "policy"
    assert doc["change"]["properties"]["in_effect"] is False
    obj = server.json(f"/v1/collections/objects/items/{KEPT}")["properties"]
    assert (obj["status"], obj["engine_status"], obj["review_state"], obj["review_action"]) == (
        "active", "active", "rejected", "delete")
    assert _objects(server)[KEPT]["status"] == "active"
    ch = server.json(f"/v1/collections/changes/items/{d_kept['change_id']}")["properties"]
    assert (ch["review_state"], ch["in_effect"]) == ("rejected", False)
    assert KEPT not in _diff(server)
    (listed,) = _proposals(server, KEPT, state="rejected")
    assert listed["object_status"] == "active"

    # pending -> accepted (a delete): it stands
    doc = _decide(server, d_gone, "accept")
    assert doc["state"] == "accepted" and doc["object_status"] == "deleted"
    obj = server.json(f"/v1/collections/objects/items/{GONE}")["properties"]
    assert (obj["status"], obj["review_state"]) == ("deleted", "accepted")
    assert _diff(server)[GONE] == "delete"

    # auto_applied -> pending -> rejected (an add): the object is off the map
    doc = _decide(server, add, "reopen")
    assert doc["state"] == "pending" and doc["object_status"] == "active"
    doc = _decide(server, doc, "reject")
    assert doc["state"] == "rejected" and doc["object_status"] is None
    assert cone not in _objects(server) and cone not in _diff(server)
    r = server.get(f"/v1/collections/objects/items/{cone}")
    assert r.status_code == 404 and r.json()["code"] == "features.not_found"
    hist = server.json(f"/v1/objects/{cone}/history")
    assert hist["object"] is None and hist["changes"]["features"][0]["properties"][
        "review_state"] == "rejected"

    # the replay: a ninth session misses both posts as the eight did and sees no cone
    n_before = len(server.json("/v1/review/proposals", limit=1000)["proposals"])
    server.store.apply(history_scene.sessions(9)[8], scene.region(), history_scene.PARAMS)
    assert server.json("/v1/revisions")["numberMatched"] == 9
    assert [p["state"] for p in _proposals(server, KEPT)] == ["rejected"]
    assert not _proposals(server, KEPT, state="pending")
    assert len(server.json("/v1/review/proposals", limit=1000)["proposals"]) == n_before
    after = _objects(server)
    assert (after[KEPT]["status"], after[KEPT]["engine_status"]) == ("active", "active")
    assert after[GONE]["status"] == "deleted" and cone not in after
    assert not any(k.startswith("add:") for k in after)
    diff = _diff(server)
    assert KEPT not in diff and diff[GONE] == "delete" and cone not in diff

    # rejected -> pending (reopen) takes the rejection back: the delete waits again
    (rej,) = _proposals(server, KEPT, state="rejected")
    doc = _decide(server, rej, "reopen")
    assert doc["state"] == "pending" and doc["object_status"] == "active"
    obj = server.json(f"/v1/collections/objects/items/{KEPT}")["properties"]
    assert (obj["status"], obj["engine_status"], obj["review_state"]) == (
        "active", "deleted", "pending")
