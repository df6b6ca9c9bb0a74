"""Review over HTTP against a real ``hdmap serve`` process over PostGIS: proposals by state,
decisions with If-Match ETags (two reviewers with the same ETag: one wins, the other gets
412), roles (an analyst reads but cannot review), every decision recorded."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor

import httpx
import pytest

from tests.integration import history_scene, scene
from tests.integration.api_server import Server, serve


@pytest.fixture(scope="module")
def server(pg_url: str) -> Iterator[Server]:
    with serve(pg_url) as s:
        yield s


def _post(s: Server, path: str, role: str = "admin", etag: str | None = None,
          comment: str | None = "checked") -> httpx.Response:
    headers = {"Authorization": f"Bearer {s.keys[role]}"}
    if etag is not None:
        headers["If-Match"] = etag
    body = None if comment is None else {"comment": comment}
    return httpx.post(s.base + path, json=body, headers=headers, timeout=30)


def test_proposals_are_listed_by_state(server: Server) -> None:
    doc = server.json("/v1/review/proposals", state="pending")
    assert doc["numberMatched"] == 3
    assert sorted(p["object_id"] for p in doc["proposals"]) == sorted(
        [*scene.REMOVED, history_scene.MOVED])
    for p in doc["proposals"]:
        assert p["change"]["properties"]["proposal_id"] == p["proposal_id"]
        assert p["change"]["properties"]["review_state"] == "pending"
    auto = server.json("/v1/review/proposals", state="auto_applied")["proposals"]
    assert [p["action"] for p in auto] == ["add"]
    one = server.get(f"/v1/review/proposals/{auto[0]['proposal_id']}")
    assert one.headers["etag"] == auto[0]["etag"]
    assert [d["reviewer"] for d in one.json()["decisions"]] == ["policy"]
    assert server.get("/v1/review/proposals", state="bogus").status_code == 400
    assert server.get("/v1/review/proposals/999999").status_code == 404


def test_two_reviewers_with_the_same_etag_one_wins_the_other_gets_412(server: Server) -> None:
    pending = server.json("/v1/review/proposals", state="pending")["proposals"]
    p = pending[0]
    path = f"/v1/review/proposals/{p['proposal_id']}"
    tag = server.get(path).headers["etag"]
    start = threading.Barrier(2)

    def decide(action: str) -> int:
        start.wait()
        return _post(server, f"{path}/{action}", etag=tag, comment=f"I say {action}").status_code

    with ThreadPoolExecutor(2) as pool:
        codes = sorted(pool.map(decide, ["accept", "reject"]))
    assert codes == [200, 412]
    after = server.get(path)
    doc = after.json()
    assert doc["version"] == 2 and after.headers["etag"] != tag
    assert len(doc["decisions"]) == 1 and doc["state"] in ("accepted", "rejected")
    assert doc["decisions"][0]["comment"] == f"I say {doc['decisions'][0]['action']}"
    # the loser fetches again and reopens with the new ETag
    r = _post(server, f"{path}/reopen", etag=after.headers["etag"], comment="look again")
    assert r.status_code == 200 and r.json()["state"] == "pending"
    assert [d["action"] for d in r.json()["decisions"]][-1] == "reopen"
    state = server.json(f"/v1/collections/changes/items/{p['change_id']}")
    assert state["properties"]["review_state"] == "pending"


def test_decisions_need_if_match_and_a_state_they_apply_to(server: Server) -> None:
    p = server.json("/v1/review/proposals", state="pending")["proposals"][-1]
    path = f"/v1/review/proposals/{p['proposal_id']}"
    r = _post(server, f"{path}/accept")
    assert r.status_code == 428 and r.json()["code"] == "review.if_match_required"
    r = _post(server, f"{path}/accept", etag='"1.99"')
    assert r.status_code == 412 and r.json()["code"] == "review.stale"
    ok = _post(server, f"{path}/reject", etag=p["etag"], comment=None)
    assert ok.status_code == 200 and ok.json()["state"] == "rejected"
    r = _post(server, f"{path}/accept", etag=ok.headers["etag"])
    assert r.status_code == 409 and r.json()["code"] == "review.bad_transition"
    assert _post(server, f"{path}/explode", etag=ok.headers["etag"]).status_code == 404
    rejected = server.json("/v1/collections/changes/items", review_state="rejected")
    assert p["change_id"] in [int(f["id"]) for f in rejected["features"]]


def test_an_analyst_reads_proposals_but_cannot_review(server: Server) -> None:
    p = server.json("/v1/review/proposals")["proposals"][0]
    path = f"/v1/review/proposals/{p['proposal_id']}"
    assert server.get(path, role="analyst").status_code == 200
    r = _post(server, f"{path}/reopen", role="analyst", etag=p["etag"])
    assert r.status_code == 403 and r.json()["code"] == "auth.forbidden"
    assert server.get(path, role="device").status_code == 403
    assert server.get(path, role=None).status_code == 401
    r = httpx.post(server.base + f"{path}/reopen", timeout=30)
    assert r.status_code == 401
