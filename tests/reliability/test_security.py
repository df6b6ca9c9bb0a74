"""Security of the HTTP API (issue 17 item 6, beyond the route-auth test in
tests/integration/test_route_auth.py), against a real ``hdmap serve`` on the embedded
default, its map seeded with the survey and change history the analysts' API tests use:

- the bundle size limits: the one-shot limit and tus' ``Tus-Max-Size`` -> 413
  ``upload.too_large``, nothing kept in the spool;
- the rate limit per key (``HDMAP_RATE_LIMIT_PER_MINUTE`` small here) -> 429 ``rate.limited``
  with ``Retry-After``, another key unaffected;
- injection attempts (SQL fragments, quotes, NUL, very long strings, unicode, traversal) in
  every filter and parameter of the OGC API, the diff and the jobs and sessions routes, and
  in every id -> a 4xx problem, never a 5xx, never data from elsewhere (a filter that cannot
  match matches nothing; a device never sees another device's job);
- path traversal in upload metadata (``filename``, ``session_id``) and in ids
  (``/v1/uploads/..%2F..``) -> refused, nothing written or removed outside the data directory;
- keys are never logged (the server's log at info level, with access logs, is grepped for
  every key secret of the run) nor stored in clear.
"""

from __future__ import annotations

import base64
import hashlib
import itertools
import json
import shutil
import urllib.parse
import uuid
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.conftest import EXAMPLE
from tests.integration import history_scene, scene
from tests.integration.stack import Stack, stack

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]
RATE = 40  # requests a minute per key in this test's server
ONESHOT_MAX = 400_000
TUS_MAX = 600_000
EVIL = ("' OR '1'='1", "1; DROP TABLE map_objects;--", "cone' UNION SELECT * FROM api_keys--",
        '"', "\\", "\x00", "a\x00b", "x" * 5000, "ℌ𝔡𝔪𝔞𝔭\u202eevil\u200b", "🚧", "NaN", "-1",
        "1e309", "99999999999999999999999", "../../etc/passwd", "%00", "%27", "{{7*7}}",
        "$(id)", "*", "%", "_", ",,,", "1..", "..", "²", "1²")  # '²'.isdigit() is True
#: values that are well-formed filters meaning "everything" (an empty list, open ranges)
WELL_FORMED = (",,,", "1..", "..")
#: (path, query parameter) pairs: every filter of the analysts' API and of the jobs list
FILTERS = [(f"/collections/{c}/items", p) for c, ps in (
    ("objects", ("bbox", "datetime", "limit", "offset", "class", "status", "f")),
    ("changes", ("bbox", "datetime", "limit", "offset", "class", "action", "session",
                 "revision", "review_state")),
    ("sessions", ("bbox", "datetime", "limit", "offset", "device"))) for p in ps] + [
    ("/diff", "from"), ("/diff", "to"), ("/diff", "bbox"), ("/diff", "f"),
    ("/revisions", "limit"), ("/revisions", "offset"), ("/jobs", "state"), ("/jobs", "limit"),
    ("/jobs", "offset"), ("/review/proposals", "state"), ("/review/proposals", "limit")]
#: routes with an id in the path
ID_ROUTES = ("/collections/objects/items/{}", "/collections/changes/items/{}",
             "/collections/sessions/items/{}", "/collections/{}", "/collections/{}/items",
             "/jobs/{}", "/sessions/{}", "/objects/{}/history", "/review/proposals/{}")


def _seed_map(data_dir: Path) -> None:
    from hdmap.store.open import open_store

    data_dir.mkdir(parents=True, exist_ok=True)
    store = open_store(str(data_dir / "map.sqlite"))
    store.import_objects(scene.survey())
    for ev in history_scene.sessions():
        store.apply(ev, scene.region(), history_scene.PARAMS)


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    root = tmp_path_factory.mktemp("security")
    _seed_map(root / "data")
    (root / "outside").mkdir()
    with stack(root / "data", workers=0, env={
            "HDMAP_RATE_LIMIT_PER_MINUTE": str(RATE), "HDMAP_ONESHOT_MAX_BYTES": str(ONESHOT_MAX),
            "HDMAP_MAX_BUNDLE_BYTES": str(TUS_MAX), "HDMAP_LOG_LEVEL": "info"}) as s:
        yield s


_n = itertools.count()


def _client(s: Stack, role: str, device: str | None = None) -> httpx.Client:
    """A client with a fresh key (each key has its own rate budget)."""
    return s.client(role, device or f"sec-{next(_n)}")


def _is_problem(r: httpx.Response) -> bool:
    return r.headers.get("content-type", "").startswith("application/problem+json") and bool(
        r.json().get("code"))


def _zip(tmp: Path, sid: str | None = None) -> tuple[bytes, str]:
    d = tmp / "b"
    shutil.copytree(EXAMPLE, d)
    manifest = json.loads((d / "manifest.json").read_text())
    if sid:
        manifest["session_id"] = sid
        (d / "manifest.json").write_text(json.dumps(manifest))
    z = Path(shutil.make_archive(str(tmp / "b"), "zip", d))
    return z.read_bytes(), manifest["session_id"]


def _b64(v: str) -> str:
    return base64.b64encode(v.encode()).decode()


# ---------------------------------------------------------------- size and rate limits


def test_one_shot_over_its_limit_is_413(server: Stack) -> None:
    body = b"\0" * (ONESHOT_MAX + 1)
    with _client(server, "device") as c:
        r = c.post("/bundles", params={"session_id": "s-big"}, content=body)
        assert r.status_code == 413 and r.json()["code"] == "upload.too_large", r.text

        def chunks() -> Iterator[bytes]:  # no Content-Length: the limit holds while streaming
            for _ in range(10):
                yield b"\0" * (ONESHOT_MAX // 5)
        r = c.post("/bundles", params={"session_id": "s-big2"}, content=chunks())
        assert r.status_code == 413 and r.json()["code"] == "upload.too_large", r.text
    spool = server.data_dir / "spool"
    assert not spool.exists() or not any(p.name.startswith("oneshot-") for p in spool.iterdir())


def test_tus_over_max_size_is_413(server: Stack) -> None:
    with _client(server, "device") as c:
        opts = httpx.options(server.url + "/v1/uploads")
        assert opts.headers["Tus-Max-Size"] == str(TUS_MAX)
        r = c.post("/uploads", headers={
            "Tus-Resumable": "1.0.0", "Upload-Length": str(TUS_MAX + 1),
            "Upload-Metadata": f"session_id {_b64('s-huge')},sha256 {_b64('0' * 64)}"})
        assert r.status_code == 413 and r.json()["code"] == "upload.too_large", r.text


def test_rate_limit_per_key_is_429_with_retry_after(server: Stack) -> None:
    with _client(server, "analyst") as c, _client(server, "analyst") as other:
        answers = [c.get("/jobs") for _ in range(RATE + 5)]
        limited = [r for r in answers if r.status_code == 429]
        assert limited, [r.status_code for r in answers]
        assert all(r.status_code in (200, 429) for r in answers)
        r = limited[0]
        assert _is_problem(r) and r.json()["code"] == "rate.limited"
        assert int(r.headers["Retry-After"]) >= 1
        assert other.get("/jobs").status_code == 200  # the limit is per key


# ---------------------------------------------------------------- injection


def _counts(s: Stack) -> dict[str, int]:
    with _client(s, "analyst") as c:
        return {coll: c.get(f"/collections/{coll}/items", params={"limit": 1}).json()[
            "numberMatched"] for coll in ("objects", "changes")}


def test_injection_in_every_filter_is_a_4xx_or_matches_nothing(server: Stack) -> None:
    base = _counts(server)
    assert base["objects"] > 0 and base["changes"] > 0  # the seeded map: there is data to leak
    faults: dict[str, str] = {}
    for (path, param), chunk in itertools.product(FILTERS, [EVIL[:13], EVIL[13:]]):
        with _client(server, "admin") as c:
            for value in chunk:
                where = f"{path}?{param}={value[:30]!r}"
                try:
                    r = c.get(path, params={param: value})
                except httpx.HTTPError as exc:  # a 500 may come with the connection reset
                    faults[where] = f"no answer: {exc}"
                    continue
                if r.status_code >= 500 or r.status_code == 429:
                    faults[where] = f"{r.status_code} {r.text[:200]}"
                elif r.status_code >= 400:
                    if not _is_problem(r):
                        faults[where] = f"{r.status_code} not a problem: {r.text[:200]}"
                elif path.endswith("/items") and param not in ("limit", "offset", "f") and (
                        value not in WELL_FORMED):
                    matched = r.json().get("numberMatched")
                    if matched:
                        faults[where] = f"200 with {matched} features"
    assert not faults, json.dumps(faults, indent=1, ensure_ascii=True)


def test_injection_in_every_id_is_a_4xx(server: Stack) -> None:
    faults: dict[str, str] = {}
    for template in ID_ROUTES:
        with _client(server, "admin") as c:
            for value in EVIL:
                if value == "..":
                    continue  # a client removes a '..' segment (another route, not an id)
                url = server.url + "/v1" + template.format(urllib.parse.quote(value, safe=""))
                try:
                    r = c.get(url)
                except httpx.HTTPError as exc:
                    faults[f"{template} {value[:30]!r}"] = f"no answer: {exc}"
                    continue
                if not 400 <= r.status_code < 500 or not _is_problem(r) or r.status_code == 429:
                    faults[f"{template} {value[:30]!r}"] = f"{r.status_code} {r.text[:200]}"
    assert not faults, json.dumps(faults, indent=1, ensure_ascii=True)


def test_a_device_never_sees_another_devices_job_whatever_it_sends(server: Stack,
                                                                     tmp_path: Path) -> None:
    data, sid = _zip(tmp_path, str(uuid.uuid4()))
    with _client(server, "device", "phone-a") as a:
        r = a.post("/bundles", params={"session_id": sid}, content=data)
        assert r.status_code in (200, 201), r.text
        job = r.json()["job_id"]
    with _client(server, "device", "phone-b") as b:
        for value in ("' OR '1'='1", "%", "*", job + "' OR '1'='1", job.upper()):
            for path in (f"/jobs/{value}", f"/sessions/{value}"):
                got = b.get(path.replace("%", "%25"))
                assert got.status_code == 404, (path, got.status_code, got.text)
        for state in ("queued", "' OR '1'='1", "queued' OR 1=1--"):
            got = b.get("/jobs", params={"state": state})
            assert got.status_code in (200, 400), got.text
            if got.status_code == 200:
                assert got.json()["numberMatched"] == 0, got.text
        assert b.get(f"/jobs/{job}").status_code == 404


# ---------------------------------------------------------------- path traversal


def _files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()
            and not p.name.endswith((".log", "-wal", "-shm", "-journal"))}


def test_traversal_in_upload_metadata_is_refused(server: Stack, tmp_path: Path) -> None:
    root = server.data_dir.parent
    before = _files(root / "outside")
    data, _ = _zip(tmp_path)
    digest = hashlib.sha256(data).hexdigest()
    with _client(server, "device") as c:
        for sid in ("../../etc/passwd", "..", "../outside/x", "a/../../b", "..%2F..",
                    "/etc/passwd", "x\x00y"):
            r = c.post("/uploads", headers={
                "Tus-Resumable": "1.0.0", "Upload-Length": str(len(data)),
                "Upload-Metadata": f"session_id {_b64(sid)},sha256 {_b64(digest)}"})
            assert r.status_code == 400 and r.json()["code"] == "upload.bad_session_id", (
                sid, r.text)
            r = c.post("/bundles", params={"session_id": sid}, content=data)
            assert r.status_code == 400 and r.json()["code"] == "upload.bad_session_id", (
                sid, r.text)
        # a file name is only a label: an upload named like a path is stored by its id
        for i, name in enumerate(("../../outside/evil.zip", "/tmp/evil.zip", "..\\..\\evil")):
            sid = str(uuid.uuid4())
            data, _ = _zip(tmp_path / str(i), sid)
            digest = hashlib.sha256(data).hexdigest()
            r = c.post("/uploads", headers={
                "Tus-Resumable": "1.0.0", "Upload-Length": str(len(data)),
                "Content-Type": "application/offset+octet-stream",
                "Upload-Metadata": f"session_id {_b64(sid)},sha256 {_b64(digest)},"
                                   f"filename {_b64(name)}"}, content=data)
            assert r.status_code in (201, 400), r.text
            if r.status_code == 400:
                assert r.json()["code"].startswith("upload."), r.text
    assert _files(root / "outside") == before
    assert not list(root.rglob("evil*")) and not Path("/tmp/evil.zip").exists()


def test_traversal_in_upload_ids_is_refused(server: Stack) -> None:
    before = _files(server.data_dir)
    with _client(server, "device") as c:
        for raw in ("..%2F..%2Fservice.sqlite", "..%2F..", "%2E%2E%2F%2E%2E%2Fmap.sqlite",
                    "..%5C..%5Cservice.sqlite", "blobs%2F..%2F..%2Fmap.sqlite", "%00",
                    "x" * 300):
            url = f"{server.url}/v1/uploads/{raw}"
            h = {"Tus-Resumable": "1.0.0"}
            for method in ("HEAD", "GET", "DELETE"):
                r = c.request(method, url, headers=h)
                assert r.status_code in (400, 404), (method, raw, r.status_code)
            r = c.patch(url, headers={**h, "Upload-Offset": "0",
                                      "Content-Type": "application/offset+octet-stream"},
                        content=b"PK")
            assert r.status_code in (400, 404) and _is_problem(r), (raw, r.text)
    assert _files(server.data_dir) >= before  # nothing removed (uploads above may add)
    assert (server.data_dir / "service.sqlite").stat().st_size > 0
    assert (server.data_dir / "map.sqlite").stat().st_size > 0


# ---------------------------------------------------------------- keys


def test_keys_are_never_logged_nor_stored_in_clear(server: Stack) -> None:
    with httpx.Client(base_url=server.url + "/v1") as c:  # a wrong key is not logged either
        wrong = "hdm_0123456789ab_" + "s3cr3t" * 5
        assert c.get("/jobs", headers={"Authorization": f"Bearer {wrong}"}).status_code == 401
        assert c.get("/jobs", headers={"X-API-Key": wrong}).status_code == 401
    secrets = [*server.keys.values(), wrong]
    assert len(secrets) > 10
    logs = {p.name: p.read_text(errors="replace") for p in server.data_dir.glob("*.log")}
    assert any("GET /v1/jobs" in t for t in logs.values()), "access logs expected at info"
    for name, text in logs.items():
        for secret in secrets:
            assert secret not in text and secret.split("_", 2)[-1] not in text, name
    for db in server.data_dir.glob("*.sqlite"):
        blob = db.read_bytes()
        for secret in secrets:
            assert secret.encode() not in blob, db.name
