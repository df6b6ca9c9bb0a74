"""The auth requirement of every route, read from the running app (its OpenAPI document and
its routing table): a route missing from ROUTES below fails the suite, so a new route cannot
ship without its roles being decided and tested. Against a real uvicorn process."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.integration.stack import Stack, stack

pytestmark = pytest.mark.integration
PUBLIC = frozenset({"public"})
DEVICE_UP = frozenset({"device", "admin"})
ANY = frozenset({"device", "analyst", "admin"})
READ = frozenset({"analyst", "admin"})
ADMIN = frozenset({"admin"})
# (method, path template) -> roles that may call it
ROUTES: dict[tuple[str, str], frozenset[str]] = {
    ("GET", "/healthz"): PUBLIC, ("GET", "/readyz"): PUBLIC,
    ("OPTIONS", "/v1/uploads"): PUBLIC,  # tus discovery
    ("POST", "/v1/uploads"): DEVICE_UP, ("HEAD", "/v1/uploads/{upload_id}"): DEVICE_UP,
    ("PATCH", "/v1/uploads/{upload_id}"): DEVICE_UP,
    ("DELETE", "/v1/uploads/{upload_id}"): DEVICE_UP,
    ("GET", "/v1/uploads/{upload_id}"): DEVICE_UP, ("POST", "/v1/bundles"): DEVICE_UP,
    ("GET", "/v1/jobs/{job_id}"): ANY, ("GET", "/v1/jobs"): ANY,
    ("POST", "/v1/jobs/{job_id}/cancel"): frozenset({"device", "admin"}),
    ("POST", "/v1/jobs/{job_id}/retry"): ADMIN, ("GET", "/v1/sessions/{session_id}"): ANY,
    ("GET", "/v1/keys"): ADMIN, ("POST", "/v1/keys"): ADMIN,
    ("DELETE", "/v1/keys/{key_id}"): ADMIN,
    ("GET", "/v1/"): READ, ("GET", "/v1/conformance"): READ, ("GET", "/v1/collections"): READ,
    ("GET", "/v1/collections/{collection_id}"): READ,
    ("GET", "/v1/collections/{collection_id}/items"): READ,
    ("GET", "/v1/collections/{collection_id}/items/{feature_id}"): READ,
    ("GET", "/v1/diff"): READ, ("GET", "/v1/revisions"): READ,
    ("GET", "/v1/objects/{object_id}/history"): READ,
    ("GET", "/v1/review/proposals"): READ,
    ("GET", "/v1/review/proposals/{proposal_id}"): READ,
    ("POST", "/v1/review/proposals/{proposal_id}/{action}"): ADMIN,
    ("GET", "/v1/ops"): READ, ("GET", "/v1/metrics"): READ,
    ("GET", "/v1/changes/{change_id}/evidence"): READ,
    ("GET", "/v1/evidence/{key}.jpg"): READ,
}
SAMPLE = {"collection_id": "objects", "action": "accept", "proposal_id": "1"}


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    with stack(tmp_path_factory.mktemp("auth"), workers=0) as s:
        yield s


def _app_routes() -> set[tuple[str, str]]:
    """Every (method, path) the application serves: the OpenAPI document plus the routes
    kept out of it (pages and their static files)."""
    import tempfile

    from fastapi.routing import APIRoute

    from hdmap.api.app import create_app
    from hdmap.config import load_settings
    from hdmap.service.context import AppContext

    with tempfile.TemporaryDirectory() as tmp:
        app = create_app(AppContext(load_settings(data_dir=Path(tmp))))
        doc = app.openapi()
        # /items is documented once per collection; its route is the template
        out = {(m.upper(), re.sub(r"^/v1/collections/[a-z]+/items$",
                                  "/v1/collections/{collection_id}/items", p))
               for p, ops in doc["paths"].items() for m in ops}
        for r in app.routes:
            if isinstance(r, APIRoute) and not r.include_in_schema:
                out |= {(m, r.path) for m in r.methods or ()}
    return out


def test_every_route_has_its_roles_decided() -> None:
    served = _app_routes()
    pages = {(m, p) for m, p in served if not p.startswith("/v1") and p not in (
        "/healthz", "/readyz")}
    missing = sorted(served - set(ROUTES) - pages)
    assert not missing, f"routes without a decided role (add them to ROUTES): {missing}"
    assert not sorted(set(ROUTES) - served), "ROUTES lists routes the app no longer serves"
    for m, p in pages:  # pages and their static files carry no data: public by design
        assert m in ("GET", "HEAD"), (m, p)


def _call(s: Stack, method: str, template: str, key: str | None) -> httpx.Response:
    path = re.sub(r"\{(\w+)\}", lambda m: SAMPLE.get(m.group(1), "no-such-id"), template)
    headers: dict[str, Any] = {"Tus-Resumable": "1.0.0"}
    if key:
        headers["Authorization"] = f"Bearer {key}"
    return httpx.request(method, s.url + path, headers=headers, timeout=30)


@pytest.mark.parametrize(("method", "template"), sorted(ROUTES))
def test_route_auth(server: Stack, method: str, template: str) -> None:
    roles = ROUTES[(method, template)]
    r = _call(server, method, template, None)
    if roles == PUBLIC:
        assert r.status_code not in (401, 403), r.text
        return
    assert r.status_code == 401, (method, template, r.status_code)
    if method != "HEAD":
        assert r.headers["content-type"].startswith("application/problem+json")
        assert r.json()["code"] == "auth.missing_key"
    bad = _call(server, method, template, "hdm_000000000000_not-a-key")
    assert bad.status_code == 401
    for role in ("device", "analyst", "admin"):
        got = _call(server, method, template, server.key(role))
        if role in roles:
            assert got.status_code not in (401, 403), (method, template, role, got.text)
        else:
            assert got.status_code == 403, (method, template, role, got.status_code)
            if method != "HEAD":
                assert got.json()["code"] == "auth.forbidden"


def test_a_device_cannot_see_another_devices_job(server: Stack, tmp_path: Path) -> None:
    import json
    import shutil

    from tests.conftest import EXAMPLE

    d = tmp_path / "b"
    shutil.copytree(EXAMPLE, d)
    z = Path(shutil.make_archive(str(tmp_path / "b"), "zip", d))
    sid = json.loads((d / "manifest.json").read_text())["session_id"]
    mine = server.key("device", "phone-1")
    r = httpx.post(f"{server.url}/v1/bundles", params={"session_id": sid},
                   content=z.read_bytes(), headers={"Authorization": f"Bearer {mine}"})
    assert r.status_code == 201, r.text
    job = r.json()["job_id"]
    other = server.key("device", "phone-2")
    for path in (f"/v1/jobs/{job}", f"/v1/sessions/{sid}"):
        assert httpx.get(server.url + path, headers={
            "Authorization": f"Bearer {mine}"}).status_code == 200
        got = httpx.get(server.url + path, headers={"Authorization": f"Bearer {other}"})
        assert got.status_code == 404  # not even its existence
    listed = httpx.get(server.url + "/v1/jobs", headers={
        "Authorization": f"Bearer {other}"}).json()
    assert listed["numberMatched"] == 0
    assert httpx.get(server.url + f"/v1/jobs/{job}", headers={
        "Authorization": f"Bearer {server.key('analyst')}"}).status_code == 200


def test_a_revoked_key_opens_nothing(server: Stack) -> None:
    admin = {"Authorization": f"Bearer {server.key('admin')}"}
    made = httpx.post(f"{server.url}/v1/keys", json={"role": "analyst", "name": "temp"},
                      headers=admin).json()
    h = {"Authorization": f"Bearer {made['key']}"}
    assert httpx.get(f"{server.url}/v1/collections", headers=h).status_code == 200
    assert httpx.delete(f"{server.url}/v1/keys/{made['key_id']}",
                        headers=admin).status_code == 204
    r = httpx.get(f"{server.url}/v1/collections", headers=h)
    assert r.status_code == 401 and r.json()["code"] == "auth.invalid_key"
