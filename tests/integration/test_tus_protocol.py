"""tus 1.0.0 at ``/v1/uploads`` and the jobs API (issue 13), against real ``hdmap serve``
processes (and real Celery workers) on the embedded default, spoken as raw HTTP (httpx)
where tuspy, a tus client others wrote, lacks the feature, and with tuspy where it has it:

- termination: ``DELETE`` -> 204; then ``HEAD`` / ``PATCH`` / ``DELETE`` -> 404; the spool
  file and the stored parts are gone;
- expiration: ``Upload-Expires`` (an RFC 9110 IMF-fixdate) on creation and on each PATCH;
  past it, ``HEAD`` / ``PATCH`` -> 410 even before the reaper ran; the reaper
  (:func:`hdmap.service.reaper.reap_once`) aborts it (spool and parts gone) and leaves a
  finished upload alone;
- creation-with-upload: a POST with a body -> 201 with ``Upload-Offset`` = the bytes sent;
  the rest by PATCH; the session's job is created;
- checksum: ``Tus-Checksum-Algorithm`` is sha1 and sha256; a wrong ``Upload-Checksum`` ->
  460 and the offset stays; an unknown algorithm -> 400; right sha1 and sha256 chunks count;
- cancel: a queued job, one waiting for mapping and one running are cancelled and never
  reach the map;
- retry ``?phase=mapping``: mapping alone (the stored perception output), once after a
  cancel (applied), once after a failed mapping (the session applied once: idempotent).

This module is also the workers' perception plug-in here (``HDMAP_PERCEPTION=
tests.integration.test_tus_protocol:slow_perception``): it detects nothing, slowly for the
sessions named in ``HDMAP_TEST_SLOW_SESSIONS``, so a job sits in ``perceiving``.
"""

from __future__ import annotations

import base64
import hashlib
import io
import json
import os
import re
import shutil
import sqlite3
import time
from collections.abc import Callable, Iterator
from datetime import UTC, datetime
from email.utils import parsedate_to_datetime
from pathlib import Path
from typing import Any

import httpx
import pytest
from tusclient import client as tus_client

from tests.conftest import EXAMPLE
from tests.integration.stack import Stack, stack

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]
TUS = {"Tus-Resumable": "1.0.0"}
OCTETS = "application/offset+octet-stream"
MIB = 1 << 20
#: RFC 9110 section 5.6.7 IMF-fixdate (RFC 7231's preferred HTTP-date)
IMF_FIXDATE = re.compile(r"^(Mon|Tue|Wed|Thu|Fri|Sat|Sun), \d{2} (Jan|Feb|Mar|Apr|May|Jun|Jul|"
                         r"Aug|Sep|Oct|Nov|Dec) \d{4} \d{2}:\d{2}:\d{2} GMT$")
SLOW_SID = "5e550000-0000-4000-8000-00000000510a"
EXPIRY_S = 6


# ---------------------------------------------------------------- the perception plug-in


class _SlowNothing:
    """Detects nothing; for the sessions in ``HDMAP_TEST_SLOW_SESSIONS`` only after 90 s of
    progress calls (each one is where the worker notices a cancel)."""

    name = "slow-nothing"

    def detect(self, session: Any, frames: Any, *, poses: Any = None,
               progress: Callable[[int, int], None] | None = None) -> Any:
        from hdmap.ports import Detections

        slow = session.session_id in os.environ.get("HDMAP_TEST_SLOW_SESSIONS", "").split(",")
        steps = 180 if slow else 0
        for i in range(steps):
            time.sleep(0.5)
            if progress is not None:
                progress(i, steps)
        return Detections.empty()


def slow_perception(settings: Any) -> Any:
    return _SlowNothing()


# ---------------------------------------------------------------- helpers


def _b64(v: str) -> str:
    return base64.b64encode(v.encode()).decode()


def _meta(sid: str, sha: str) -> str:
    return f"session_id {_b64(sid)},sha256 {_b64(sha)},filename {_b64(sid + '.zip')}"


def _pairs(header: str) -> set[tuple[str, str]]:
    """``Upload-Metadata`` as a set of (key, decoded value): the pairs' order is no matter
    (PostgreSQL's JSONB keeps its own)."""
    out = set()
    for item in filter(None, header.split(",")):
        key, _, value = item.strip().partition(" ")
        out.add((key, base64.b64decode(value).decode()))
    return out


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _digest(algo: str, data: bytes) -> str:
    return f"{algo} {base64.b64encode(hashlib.new(algo, data).digest()).decode()}"


def _bundle(tmp: Path, sid: str) -> bytes:
    """The example bundle under session id ``sid``, zipped."""
    d = tmp / f"b-{sid}"
    shutil.copytree(EXAMPLE, d)
    m = json.loads((d / "manifest.json").read_text())
    m["session_id"] = sid
    (d / "manifest.json").write_text(json.dumps(m))
    return Path(shutil.make_archive(str(tmp / sid), "zip", d)).read_bytes()


def _auth(s: Stack, device: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {s.key('device', device)}", **TUS}


def _create(s: Stack, h: dict[str, str], sid: str, sha: str, length: int,
            body: bytes | None = None, **extra: str) -> httpx.Response:
    headers = {**h, "Upload-Length": str(length), "Upload-Metadata": _meta(sid, sha), **extra}
    if body is not None:
        headers["Content-Type"] = OCTETS
    return httpx.post(f"{s.url}/v1/uploads", headers=headers, content=body, timeout=60)


def _patch(url: str, h: dict[str, str], offset: int, body: bytes,
           **extra: str) -> httpx.Response:
    return httpx.patch(url, headers={**h, "Upload-Offset": str(offset), "Content-Type": OCTETS,
                                     **extra}, content=body, timeout=60)


def _head(url: str, h: dict[str, str]) -> httpx.Response:
    return httpx.head(url, headers=h, timeout=30)


def _leftovers(s: Stack, sid: str, upload_id: str) -> dict[str, list[str]]:
    """What of an upload is on disk: spool files (bytes not yet a part, the lock) and the
    blob store's multipart part directories."""
    spool = sorted(p.name for p in (s.data_dir / "spool").glob(f"{upload_id}*"))
    parts = sorted(p.name for p in (s.data_dir / "blobs" / "bundles" / sid).glob(
        f"{upload_id}.zip.mp-*"))
    return {"spool": spool, "parts": parts}


def _upload_row(s: Stack, upload_id: str) -> dict[str, Any]:
    with sqlite3.connect(s.data_dir / "service.sqlite") as c:
        c.row_factory = sqlite3.Row
        row = c.execute("SELECT * FROM uploads WHERE upload_id = ?", (upload_id,)).fetchone()
    assert row is not None
    return dict(row)


def _map_counts(s: Stack) -> tuple[int, set[str]]:
    """Revisions of the embedded map and the sessions applied to it."""
    db = s.data_dir / "map.sqlite"
    if not db.exists():
        return 0, set()
    with sqlite3.connect(db) as c:
        tables = {r[0] for r in c.execute("SELECT name FROM sqlite_master")}
        if "map_revisions" not in tables:
            return 0, set()
        n = int(c.execute("SELECT count(*) FROM map_revisions").fetchone()[0])
        sessions = {r[0] for r in c.execute("SELECT session_id FROM session_evidence")}
    return n, sessions


@pytest.fixture(scope="module")
def tus(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    """The API alone (no workers): jobs stay queued."""
    with stack(tmp_path_factory.mktemp("tus") / "data", workers=0) as s:
        yield s


# ---------------------------------------------------------------- discovery


def test_options_advertises_the_extensions_and_checksum_algorithms(tus: Stack) -> None:
    r = httpx.options(f"{tus.url}/v1/uploads")
    assert r.status_code == 204
    assert r.headers["Tus-Version"] == "1.0.0"
    assert set(r.headers["Tus-Extension"].split(",")) >= {
        "creation", "creation-with-upload", "termination", "checksum", "expiration"}
    assert set(r.headers["Tus-Checksum-Algorithm"].split(",")) == {"sha1", "sha256"}
    assert int(r.headers["Tus-Max-Size"]) > 0


# ---------------------------------------------------------------- termination


def test_termination_frees_the_spool_and_parts_and_the_url_is_gone(tus: Stack) -> None:
    h = _auth(tus, "term-phone")
    sid = "7e570000-0000-4000-8000-000000000001"
    data = os.urandom(7 * MIB)  # over one 5 MiB part (HDMAP_S3_MULTIPART_MB=5 in the stack)
    sha = _sha256(data)
    # tuspy creates the upload and sends its first 6 MiB (with a sha1 checksum)
    client = tus_client.TusClient(tus.url + "/v1/uploads",
                                  headers={"Authorization": h["Authorization"]})
    up = client.uploader(file_stream=io.BytesIO(data), chunk_size=6 * MIB,
                         upload_checksum=True, metadata={"session_id": sid, "sha256": sha})
    up.upload_chunk()
    assert up.offset == 6 * MIB and up.url
    url = str(up.url)
    upload_id = url.rsplit("/", 1)[1]
    # a full spool became the first stored part; 512 KiB more wait in the next spool file
    r = _patch(url, h, 6 * MIB, data[6 * MIB:6 * MIB + 512 * 1024])
    assert r.status_code == 204 and r.headers["Upload-Offset"] == str(6 * MIB + 512 * 1024)
    r = _head(url, h)
    assert r.status_code == 200 and r.headers["Upload-Offset"] == str(6 * MIB + 512 * 1024)
    on_disk = _leftovers(tus, sid, upload_id)
    assert f"{upload_id}.00002" in on_disk["spool"], on_disk
    assert (tus.data_dir / "spool" / f"{upload_id}.00002").stat().st_size == 512 * 1024
    assert len(on_disk["parts"]) == 1
    part_dir = tus.data_dir / "blobs" / "bundles" / sid / on_disk["parts"][0]
    assert [p.stat().st_size for p in part_dir.iterdir()] == [6 * MIB]

    r = httpx.delete(url, headers=h, timeout=30)
    assert r.status_code == 204, r.text
    assert r.headers["Tus-Resumable"] == "1.0.0"
    assert _leftovers(tus, sid, upload_id) == {"spool": [], "parts": []}
    assert not (tus.data_dir / "blobs" / "bundles" / sid / f"{upload_id}.zip").exists()
    assert _upload_row(tus, upload_id)["state"] == "terminated"
    # every later request to the URL: 404 (tus 1.0.0: 404 or 410), no Upload-Offset
    r = _head(url, h)
    assert r.status_code == 404 and "Upload-Offset" not in r.headers
    r = _patch(url, h, 6 * MIB + 512 * 1024, data[6 * MIB + 512 * 1024:])
    assert r.status_code == 404 and r.json()["code"] == "upload.not_found", r.text
    assert httpx.delete(url, headers=h, timeout=30).status_code == 404
    assert httpx.get(url, headers=h, timeout=30).status_code == 404
    assert _leftovers(tus, sid, upload_id) == {"spool": [], "parts": []}  # the PATCH wrote none
    # the same session and bytes again is a new upload from 0, not the terminated one
    r = _create(tus, h, sid, sha, len(data))
    assert r.status_code == 201 and r.headers["Upload-Offset"] == "0"
    assert r.headers["Location"] != url


def _upload_rows(s: Stack) -> int:
    with sqlite3.connect(s.data_dir / "service.sqlite") as c:
        return int(c.execute("SELECT count(*) FROM uploads").fetchone()[0])


def test_ended_uploads_refuse_every_patch_and_leave_no_empty_folder(tus: Stack,
                                                                    tmp_path: Path) -> None:
    """A PATCH to a finished, refused or terminated upload is refused even at its end offset
    (tus: 409 / 404); ``Upload-Length: 0`` is refused at creation (nothing would ever finish
    it); and no ended upload leaves a folder in the blob store."""
    h = _auth(tus, "ended-phone")
    bundles = tus.data_dir / "blobs" / "bundles"
    # finished: a PATCH with bytes, at the end offset or any other, is 409 (was 204 at the
    # end); an empty PATCH at the end appends nothing and is 204 (tus-py-client's recovery
    # after a creation answered with a finished upload: test_service's "the same bundle again")
    sid = "e4d00000-0000-4000-8000-000000000001"
    z = _bundle(tmp_path, sid)
    r = _create(tus, h, sid, _sha256(z), len(z), body=z)
    assert r.status_code == 201 and r.headers["Upload-Offset"] == str(len(z)), r.text
    url = r.headers["Location"]
    for offset, body in ((len(z), b"x"), (0, z[:10]), (0, b"")):
        r = _patch(url, h, offset, body)
        assert r.status_code == 409, (offset, r.status_code, r.text)
        assert r.json()["code"] == "upload.finished"
        assert r.headers["Upload-Offset"] == str(len(z))
    r = _patch(url, h, len(z), b"")
    assert r.status_code == 204 and r.headers["Upload-Offset"] == str(len(z)), r.text
    assert _head(url, h).headers["Hdmap-Job-Id"]  # what a client learns after the 409
    # refused by the quick checks (not a zip): 422, then 409 at its end, no folder left
    sid = "e4d00000-0000-4000-8000-000000000002"
    junk = b"not a zip at all" * 100
    r = _create(tus, h, sid, _sha256(junk), len(junk))
    url = r.headers["Location"]
    r = _patch(url, h, 0, junk)
    assert r.status_code == 422 and r.json()["code"] == "zip.bad_zip", r.text
    r = _patch(url, h, len(junk), b"")
    assert r.status_code == 409 and r.json()["code"] == "upload.finished", r.text
    assert not (bundles / sid).exists(), sorted((bundles / sid).rglob("*"))
    # terminated with a part stored: nothing of it, not even its session's folder
    sid = "e4d00000-0000-4000-8000-000000000003"
    data = os.urandom(6 * MIB)
    r = _create(tus, h, sid, _sha256(data + b"rest"), len(data) + 4)
    url = r.headers["Location"]
    assert _patch(url, h, 0, data).status_code == 204
    assert (bundles / sid).is_dir()
    assert httpx.delete(url, headers=h, timeout=30).status_code == 204
    assert not (bundles / sid).exists(), sorted((bundles / sid).rglob("*"))
    # Upload-Length 0: refused, no upload made
    before = _upload_rows(tus)
    sid = "e4d00000-0000-4000-8000-000000000004"
    r = _create(tus, h, sid, _sha256(b""), 0)
    assert r.status_code == 400 and r.json()["code"] == "upload.bad_length", r.text
    assert _upload_rows(tus) == before and not (bundles / sid).exists()


# ---------------------------------------------------------------- creation-with-upload


def test_creation_with_upload_then_patch_the_rest_creates_the_job(tus: Stack,
                                                                  tmp_path: Path) -> None:
    h = _auth(tus, "cwu-phone")
    sid = "c0e50000-0000-4000-8000-000000000001"
    z = _bundle(tmp_path, sid)
    sha, half = _sha256(z), len(z) // 2
    r = _create(tus, h, sid, sha, len(z), body=z[:half])
    assert r.status_code == 201, r.text
    assert r.headers["Upload-Offset"] == str(half) and r.headers["Tus-Resumable"] == "1.0.0"
    assert "Hdmap-Job-Id" not in r.headers
    url = r.headers["Location"]
    assert url.startswith(f"{tus.url}/v1/uploads/")
    assert _head(url, h).headers["Upload-Offset"] == str(half)
    r = _patch(url, h, half, z[half:])
    assert r.status_code == 204, r.text
    assert r.headers["Upload-Offset"] == str(len(z))
    assert r.headers["Hdmap-Session-Id"] == sid
    job_id = r.headers["Hdmap-Job-Id"]
    assert r.headers["Hdmap-Job-Url"] == f"{tus.url}/v1/jobs/{job_id}"
    job = httpx.get(r.headers["Hdmap-Job-Url"], headers=h, timeout=30).json()
    assert job["job_id"] == job_id and job["session_id"] == sid and job["state"] == "queued"
    assert job["device_id"] == "cwu-phone"
    info = httpx.get(url, headers=h, timeout=30).json()
    assert info["state"] == "completed" and info["job_id"] == job_id
    assert info["offset"] == info["length"] == len(z)
    stored = tus.data_dir / "blobs" / "bundles" / sid / f"{url.rsplit('/', 1)[1]}.zip"
    assert _sha256(stored.read_bytes()) == sha
    # a finished upload is a session now: not terminated (a deviation from tus, see report)
    r = httpx.delete(url, headers=h, timeout=30)
    assert r.status_code == 409 and r.json()["code"] == "upload.finished"

    # the whole bundle in the POST: finished at once, its job in the creation's answer
    sid2 = "c0e50000-0000-4000-8000-000000000002"
    z2 = _bundle(tmp_path, sid2)
    r = _create(tus, h, sid2, _sha256(z2), len(z2), body=z2)
    assert r.status_code == 201, r.text
    assert r.headers["Upload-Offset"] == str(len(z2)) and r.headers["Hdmap-Session-Id"] == sid2
    job2 = r.headers["Hdmap-Job-Id"]
    assert httpx.get(f"{tus.url}/v1/jobs/{job2}", headers=h, timeout=30).json()["state"] == \
        "queued"
    # the same again: the same finished upload and job, nothing counted twice
    again = _create(tus, h, sid2, _sha256(z2), len(z2), body=z2)
    assert again.status_code == 201 and again.headers["Hdmap-Job-Id"] == job2
    assert again.headers["Location"] == r.headers["Location"]
    assert again.headers["Upload-Offset"] == str(len(z2))


def test_creation_with_upload_with_a_wrong_checksum_keeps_nothing(tus: Stack,
                                                                 tmp_path: Path) -> None:
    h = _auth(tus, "cwu-phone-2")
    sid = "c0e50000-0000-4000-8000-000000000003"
    z = _bundle(tmp_path, sid)
    r = _create(tus, h, sid, _sha256(z), len(z), body=z[:1000],
                **{"Upload-Checksum": _digest("sha256", b"other bytes")})
    assert r.status_code == 460 and r.json()["code"] == "upload.checksum_mismatch", r.text
    # a body without its Content-Type is refused, not silently dropped
    r = httpx.post(f"{tus.url}/v1/uploads", content=z[:1000], timeout=60, headers={
        **h, "Upload-Length": str(len(z)), "Upload-Metadata": _meta(sid, _sha256(z)),
        "Content-Type": "application/zip"})
    assert r.status_code == 415 and r.json()["code"] == "tus.content_type", r.text
    assert r.headers["Tus-Resumable"] == "1.0.0"
    r = _create(tus, h, sid, _sha256(z), len(z))  # the client starts over: resumes at 0
    assert r.status_code == 201 and r.headers["Upload-Offset"] == "0"
    r = _patch(r.headers["Location"], h, 0, z, **{"Upload-Checksum": _digest("sha256", z)})
    assert r.status_code == 204 and r.headers["Hdmap-Job-Id"], r.text


# ---------------------------------------------------------------- checksum


def test_checksums_wrong_is_460_and_the_offset_stays_right_ones_count(tus: Stack,
                                                                      tmp_path: Path) -> None:
    h = _auth(tus, "sum-phone")
    sid = "c5e50000-0000-4000-8000-000000000001"
    z = _bundle(tmp_path, sid)
    n1 = len(z) // 3
    r = _create(tus, h, sid, _sha256(z), len(z))
    assert r.status_code == 201 and r.headers["Upload-Offset"] == "0"
    url = r.headers["Location"]
    upload_id = url.rsplit("/", 1)[1]

    r = _patch(url, h, 0, z[:n1], **{"Upload-Checksum": _digest("sha1", z[1:n1 + 1])})
    assert r.status_code == 460 and r.json()["code"] == "upload.checksum_mismatch", r.text
    assert _head(url, h).headers["Upload-Offset"] == "0"
    assert (tus.data_dir / "spool" / f"{upload_id}.00001").stat().st_size == 0  # dropped
    r = _patch(url, h, 0, z[:n1], **{"Upload-Checksum": _digest("md5", z[:n1])})
    assert r.status_code == 400 and r.json()["code"] == "upload.bad_checksum_algorithm"
    assert _head(url, h).headers["Upload-Offset"] == "0"
    r = _patch(url, h, 0, z[:n1], **{"Upload-Checksum": _digest("sha1", z[:n1])})
    assert r.status_code == 204, r.text
    assert r.headers["Upload-Offset"] == str(n1)

    r = _patch(url, h, n1, z[n1:], **{"Upload-Checksum": _digest("sha256", z[:n1])})
    assert r.status_code == 460 and r.headers["Upload-Offset"] == str(n1), r.text
    assert _head(url, h).headers["Upload-Offset"] == str(n1)
    # the dropped chunk does not poison the whole bundle's running sha256: completion passes
    r = _patch(url, h, n1, z[n1:], **{"Upload-Checksum": _digest("sha256", z[n1:])})
    assert r.status_code == 204, r.text
    assert r.headers["Upload-Offset"] == str(len(z)) and r.headers["Hdmap-Job-Id"]

    # tuspy (sha1 checksums on every chunk) in small chunks: the same outcome
    sid2 = "c5e50000-0000-4000-8000-000000000002"
    z2 = _bundle(tmp_path, sid2)
    client = tus_client.TusClient(tus.url + "/v1/uploads",
                                  headers={"Authorization": h["Authorization"]})
    up = client.uploader(file_stream=io.BytesIO(z2), chunk_size=16 << 10, upload_checksum=True,
                         metadata={"session_id": sid2, "sha256": _sha256(z2)})
    assert up.checksum_algorithm_name == "sha1"
    up.upload()
    info = httpx.get(str(up.url), headers=h, timeout=30).json()
    assert info["state"] == "completed" and info["offset"] == len(z2) and info["job_id"]


def test_tus_headers_on_errors_and_metadata_on_head(tus: Stack) -> None:
    """tus 1.0.0: ``Tus-Resumable`` in every response but OPTIONS' (errors too), and a HEAD
    of an upload with metadata answers ``Upload-Metadata`` as the client sent it."""
    h = _auth(tus, "hdr-phone")
    sid, sha = "4ead0000-0000-4000-8000-000000000001", "ab" * 32
    r = _create(tus, h, sid, sha, 100)
    assert r.status_code == 201
    url = r.headers["Location"]
    head = _head(url, h)
    assert head.status_code == 200 and head.headers["Upload-Length"] == "100"
    assert head.headers["Cache-Control"] == "no-store"
    assert _pairs(head.headers.get("Upload-Metadata", "")) == _pairs(_meta(sid, sha))
    r = _patch(url, h, 5, b"x")
    assert r.status_code == 409 and r.headers.get("Tus-Resumable") == "1.0.0"
    r = _patch(url, h, 0, b"x", **{"Upload-Checksum": _digest("sha1", b"y")})
    assert r.status_code == 460 and r.headers.get("Tus-Resumable") == "1.0.0"
    r = _head(f"{tus.url}/v1/uploads/{'0' * 32}", h)
    assert r.status_code == 404 and r.headers.get("Tus-Resumable") == "1.0.0"


# ---------------------------------------------------------------- expiration


@pytest.fixture(scope="module")
def short_lived(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    """Uploads expire after EXPIRY_S; the server's own reaper is off (the test runs it)."""
    with stack(tmp_path_factory.mktemp("tus-exp") / "data", workers=0, env={
            "HDMAP_UPLOAD_EXPIRY_S": str(EXPIRY_S), "HDMAP_REAPER_INTERVAL_S": "3600"}) as s:
        yield s


def test_expired_upload_is_410_and_the_reaper_aborts_it(short_lived: Stack,
                                                        tmp_path: Path) -> None:
    s = short_lived
    h = _auth(s, "exp-phone")
    sid = "e4e10000-0000-4000-8000-000000000001"
    data = os.urandom(7 * MIB)
    t0 = datetime.now(UTC)
    r = _create(s, h, sid, _sha256(data), len(data))
    assert r.status_code == 201, r.text
    expires = r.headers["Upload-Expires"]
    assert IMF_FIXDATE.match(expires), expires
    when = parsedate_to_datetime(expires)
    assert abs((when - t0).total_seconds() - EXPIRY_S) < 3, (expires, t0)
    url = r.headers["Location"]
    upload_id = url.rsplit("/", 1)[1]
    r = _patch(url, h, 0, data[:6 * MIB])  # a full spool: the first stored part
    assert r.status_code == 204, r.text
    assert r.headers["Upload-Expires"] == expires  # on every PATCH (MUST)
    r = _patch(url, h, 6 * MIB, data[6 * MIB:6 * MIB + 1000])  # and 1000 bytes in the spool
    assert r.status_code == 204 and r.headers["Upload-Expires"] == expires, r.text
    assert _head(url, h).headers["Upload-Expires"] == expires
    on_disk = _leftovers(s, sid, upload_id)
    assert f"{upload_id}.00002" in on_disk["spool"] and len(on_disk["parts"]) == 1
    # a finished upload, made before the expiry too
    sid2 = "e4e10000-0000-4000-8000-000000000002"
    z = _bundle(tmp_path, sid2)
    done = _create(s, h, sid2, _sha256(z), len(z), body=z)
    assert done.status_code == 201 and done.headers["Hdmap-Job-Id"], done.text
    done_url = done.headers["Location"]

    time.sleep(max(0.0, (when - datetime.now(UTC)).total_seconds()) + 1.5)
    # past Upload-Expires: 410 at once, before any reaper round
    r = _head(url, h)
    assert r.status_code == 410 and "Upload-Offset" not in r.headers
    r = _patch(url, h, 6 * MIB + 1000, data[6 * MIB + 1000:])
    assert r.status_code == 410 and r.json()["code"] == "upload.expired", r.text
    assert _upload_row(s, upload_id)["state"] == "uploading"
    assert len(_leftovers(s, sid, upload_id)["parts"]) == 1  # not aborted yet

    from hdmap.config import Settings
    from hdmap.service.context import AppContext
    from hdmap.service.reaper import reap_once

    fields = {k[6:].lower(): v for k, v in s.env.items() if k.startswith("HDMAP_")}
    ctx = AppContext(Settings(**fields))
    assert ctx.settings.service_db_url().endswith(str((s.data_dir / "service.sqlite").resolve()))
    try:
        # left on this host by an upload another machine's reaper ended, and by none at all
        spool = ctx.settings.spool_dir()
        stale = [spool / f"{done_url.rsplit('/', 1)[1]}.00001", spool / "nosuchupload.lock"]
        for f in stale:
            f.write_bytes(b"x")
            os.utime(f, (time.time() - 3600, time.time() - 3600))
        done_round = reap_once(ctx)
        assert done_round["uploads_expired"] == 1, done_round
        assert not any(f.exists() for f in stale)  # swept: old, and no upload writes them
        assert reap_once(ctx)["uploads_expired"] == 0  # once
        fresh = spool / "nosuchupload.lock"
        fresh.write_bytes(b"")
        assert ctx.uploads.sweep_spool() == 0 and fresh.exists()  # too young to judge
        fresh.unlink()
    finally:
        ctx.engine.dispose()
    assert _upload_row(s, upload_id)["state"] == "expired"
    assert _leftovers(s, sid, upload_id) == {"spool": [], "parts": []}
    assert _head(url, h).status_code == 410
    # the finished upload is a session: untouched by the expiry and the reaper
    r = _head(done_url, h)
    assert r.status_code == 200 and r.headers["Upload-Offset"] == str(len(z))
    assert _upload_row(s, done_url.rsplit("/", 1)[1])["state"] == "completed"
    assert (s.data_dir / "blobs" / "bundles" / sid2 / f"{done_url.rsplit('/', 1)[1]}.zip"
            ).exists()


# ---------------------------------------------------------------- jobs: cancel and retry


@pytest.fixture(scope="module")
def jobs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    """API with no workers at first (the tests start them by queue)."""
    with stack(tmp_path_factory.mktemp("tus-jobs") / "data", workers=0, env={
            "HDMAP_PERCEPTION": "tests.integration.test_tus_protocol:slow_perception",
            "HDMAP_TEST_SLOW_SESSIONS": SLOW_SID}) as s:
        yield s


def _queues(s: Stack) -> set[str]:
    return {str(p.args[p.args.index("--queues") + 1]) for p in s.workers
            if p.poll() is None}


def _oneshot(s: Stack, tmp: Path, sid: str, device: str = "job-phone") -> str:
    z = _bundle(tmp, sid)
    r = httpx.post(f"{s.url}/v1/bundles", params={"session_id": sid, "sha256": _sha256(z)},
                   content=z, headers={"Authorization": f"Bearer {s.key('device', device)}"},
                   timeout=60)
    assert r.status_code == 201, r.text
    return str(r.json()["job_id"])


def _job(s: Stack, job_id: str) -> dict[str, Any]:
    with s.client() as c:
        r = c.get(f"/jobs/{job_id}")
    assert r.status_code == 200, r.text
    body: dict[str, Any] = r.json()
    return body


def _retry(s: Stack, job_id: str, phase: str) -> httpx.Response:
    with s.client() as c:
        return c.post(f"/jobs/{job_id}/retry", params={"phase": phase})


def test_cancel_queued_waiting_and_running_jobs_never_reach_the_map(jobs: Stack,
                                                                    tmp_path: Path) -> None:
    s = jobs
    assert _map_counts(s)[0] == 0
    # 1. queued (no worker yet)
    q = _oneshot(s, tmp_path, "ca9c0000-0000-4000-8000-00000000000a")
    assert _job(s, q)["state"] == "queued"
    with s.client("analyst") as c:
        r = c.post(f"/jobs/{q}/cancel")
        assert r.status_code == 403 and r.json()["code"] == "auth.forbidden"
    with s.client("device", "another-phone") as c:
        assert c.post(f"/jobs/{q}/cancel").status_code == 404  # not its job
    with s.client() as c:
        r = c.post(f"/jobs/{q}/cancel")
        assert r.status_code == 200, r.text
        job = r.json()
        assert job["state"] == "cancelled" and job["error"]["code"] == "job.cancelled"
        assert job["finished_at"] is not None
        r = c.post(f"/jobs/{q}/cancel")
        assert r.status_code == 409 and r.json()["code"] == "job.finished"

    # 2. running: a perception worker takes the slow session into perceiving; cancel it there
    s.start_worker(queues="perception")
    slow = _oneshot(s, tmp_path, SLOW_SID)
    job = s.wait_job(slow, 180, states=("perceiving", "mapping", "succeeded", "failed"))
    assert job["state"] == "perceiving", job
    with s.client() as c:
        r = c.post(f"/jobs/{slow}/cancel")
        assert r.status_code == 200 and r.json()["state"] == "cancelled", r.text
    cancelled_at = time.monotonic()

    # 3. a job perceived, waiting for a mapping worker; its device cancels it
    m = _oneshot(s, tmp_path, "ca9c0000-0000-4000-8000-00000000000b")
    job = s.wait_job(m, 180, states=("mapping", "succeeded", "failed", "cancelled"))
    assert job["state"] == "mapping" and job["stage"] == "mapping", job
    # the one perception worker went on to it long before the slow detector's 90 s: the
    # running job stopped at its cancel
    assert time.monotonic() - cancelled_at < 75, s.logs()
    with s.client("device", "job-phone") as c:
        r = c.post(f"/jobs/{m}/cancel")
        assert r.status_code == 200 and r.json()["state"] == "cancelled", r.text

    # 4. a mapping worker: the cancelled job's mapping message is consumed and skipped (a
    # job published after it finishes first-in-first-out behind it), nothing is applied
    s.start_worker(queues="mapping")
    sentinel_sid = "ca9c0000-0000-4000-8000-00000000000c"
    sentinel = _oneshot(s, tmp_path, sentinel_sid)
    job = s.wait_job(sentinel, 240)
    assert job["state"] == "succeeded" and job["result"]["applied"] is True, (job, s.logs())
    time.sleep(3)  # a reaper round or two: nothing resends a cancelled job
    assert _map_counts(s) == (1, {sentinel_sid})
    for job_id in (q, slow, m):
        job = _job(s, job_id)
        assert job["state"] == "cancelled" and job["result"] is None, job
    assert "attempts" not in _job(s, q)["timings"]  # never claimed
    assert _job(s, m)["timings"]["attempts"] == {"perception": 1}  # mapping never claimed
    assert _job(s, slow)["timings"]["attempts"] == {"perception": 1}
    assert not (s.data_dir / "blobs" / "perceived" / f"{SLOW_SID}.npz").exists()

    # 5. retry ?phase=mapping of the job cancelled while it waited for mapping: mapping alone,
    # from the stored perception output
    before = _job(s, m)
    r = _retry(s, m, "mapping")
    assert r.status_code == 200 and r.json()["state"] == "mapping", r.text
    job = s.wait_job(m, 240)
    assert job["state"] == "succeeded" and job["result"]["applied"] is True, (job, s.logs())
    assert job["timings"]["attempts"] == {"perception": 1, "mapping": 1}
    assert job["timings"]["perceiving"] == before["timings"]["perceiving"]  # not redone
    assert job["timings"]["validating"] == before["timings"]["validating"]
    assert job["timings"]["mapping"]["seconds"] >= 0
    assert _map_counts(s) == (2, {sentinel_sid, "ca9c0000-0000-4000-8000-00000000000b"})
    # ... and of the one cancelled mid-perception: nothing stored to map from -> failed
    r = _retry(s, slow, "mapping")
    assert r.status_code == 200, r.text
    job = s.wait_job(slow, 240)
    assert job["state"] == "failed" and job["error"]["code"] == "bundle.not_found", job
    assert job["timings"]["attempts"] == {"perception": 1, "mapping": 1}
    assert _map_counts(s)[0] == 2


def test_retry_mapping_alone_after_a_failed_mapping_applies_once(jobs: Stack,
                                                                tmp_path: Path) -> None:
    s = jobs
    for queues in ("perception", "mapping"):
        if queues not in _queues(s):
            s.start_worker(queues=queues)
    sid = "4e740000-0000-4000-8000-000000000001"
    job_id = _oneshot(s, tmp_path, sid)
    job = s.wait_job(job_id, 240)
    assert job["state"] == "succeeded" and job["result"]["applied"] is True, (job, s.logs())
    assert job["timings"]["attempts"] == {"perception": 1, "mapping": 1}
    revisions, applied = _map_counts(s)
    assert sid in applied
    r = _retry(s, job_id, "mapping")  # docs/service.md: only a failed or cancelled job
    assert r.status_code == 409 and r.json()["code"] == "job.not_retryable", r.text
    perceived = s.data_dir / "blobs" / "perceived" / f"{sid}.npz"
    stored = perceived.read_bytes()

    # a mapping whose success was never recorded (it applied, then the job was marked
    # failed: an outage that outlasted the retries); its perception output is gone too
    with sqlite3.connect(s.data_dir / "service.sqlite") as c:
        c.execute("UPDATE jobs SET state = 'failed', error_code = 'infra.database', "
                  "error_message = 'test', result = NULL WHERE job_id = ?", (job_id,))
    perceived.unlink()
    r = _retry(s, job_id, "mapping")
    assert r.status_code == 200 and r.json()["state"] == "mapping", r.text
    job = s.wait_job(job_id, 240)
    assert job["state"] == "failed" and job["error"]["code"] == "bundle.not_found", job
    assert job["timings"]["attempts"] == {"perception": 1, "mapping": 2}

    # after the failed mapping: the output is back; mapping alone again -> succeeded, the
    # session not applied a second time
    perceived.write_bytes(stored)
    perceiving = job["timings"]["perceiving"]
    r = _retry(s, job_id, "mapping")
    assert r.status_code == 200, r.text
    job = s.wait_job(job_id, 240)
    assert job["state"] == "succeeded", (job, s.logs())
    assert job["timings"]["attempts"] == {"perception": 1, "mapping": 3}
    assert job["timings"]["perceiving"] == perceiving
    assert job["result"]["applied"] is False and job["error"] is None
    assert _map_counts(s) == (revisions, applied)
