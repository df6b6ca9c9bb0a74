"""Service I end to end, with real processes: uploads over tus (tuspy, a client others wrote,
and our own ``hdmap upload``) through a link that drops, jobs through real Celery workers
(perception, then mapping), on PostGIS + Redis + S3 (moto's server) and on the embedded
default (SQLite, local blobs, SQLite broker)."""

from __future__ import annotations

import base64
import hashlib
import json
import os
import shutil
import signal
import sqlite3
import subprocess
import time
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import boto3
import httpx
import pytest
from sqlalchemy import text
from tusclient import client as tus_client

from hdmap.lab.sim.session import SimOptions
from hdmap.lab.sim.truth import map_objects
from hdmap.lab.sim.world import WorldSpec
from hdmap.lab.sim.write import simulate
from hdmap.store.open import open_store
from hdmap.store.postgis import make_engine
from tests.conftest import EXAMPLE
from tests.integration.conftest import ADMIN_URL
from tests.integration.stack import HDMAP, REPO, CuttingProxy, fresh_pg, moto_server, stack

pytestmark = pytest.mark.integration


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One rendered drive (8 s at 10 fps) in a world with planted changes, zipped."""
    root = tmp_path_factory.mktemp("svc-sim")
    res = simulate(root / "sim", SimOptions(sessions=1, seed=4, fps=10.0, duration_s=8.0,
                                            train_every=0), WorldSpec(seed=4))
    s = res.sessions[0]
    z = Path(shutil.make_archive(str(root / s.session_id), "zip", res.bundle(s)))
    return {"zip": z, "dir": res.bundle(s), "sid": s.session_id,
            "survey": root / "sim" / "truth" / "hdmap_before.geojson"}


BAD_SID = "0badc0de-0000-4000-8000-000000000001"


def bad_gnss_bundle(tmp: Path, session_id: str = BAD_SID) -> Path:
    """The example bundle with its GNSS rows out of time order (a validation error the quick
    checks do not look for: the worker's validating stage must catch it)."""
    d = tmp / "bad"
    shutil.copytree(EXAMPLE, d)
    lines = (d / "gnss.csv").read_text().splitlines()
    lines[2], lines[3] = lines[3], lines[2]
    (d / "gnss.csv").write_text("\n".join(lines) + "\n")
    m = json.loads((d / "manifest.json").read_text())
    m["session_id"] = session_id
    (d / "manifest.json").write_text(json.dumps(m))
    return Path(shutil.make_archive(str(tmp / session_id), "zip", d))


def tus_upload(url: str, key: str, path: Path, session_id: str, chunk: int,
               proxy: CuttingProxy | None = None, cut_at: int | None = None) -> str:
    """Upload with tuspy (checksums on, retries on); returns the upload URL."""
    base = url if proxy is None else f"http://127.0.0.1:{proxy.port}"
    c = tus_client.TusClient(base + "/v1/uploads", headers={"Authorization": f"Bearer {key}"})
    up = c.uploader(str(path), chunk_size=chunk, retries=5, retry_delay=1,
                    upload_checksum=True,
                    metadata={"session_id": session_id, "sha256": sha256(path),
                              "filename": path.name})
    if proxy is not None and cut_at is not None:
        proxy.cut_after(cut_at)
    up.upload()
    assert up.url is not None
    return str(up.url)


def job_of(s: Any, upload_url: str, key: str) -> dict[str, Any]:
    """The upload's JSON (asked of the API directly: the proxy may be gone)."""
    r = httpx.get(f"{s.url}/v1/uploads/{upload_url.rsplit('/', 1)[1]}",
                  headers={"Authorization": f"Bearer {key}"})
    assert r.status_code == 200, r.text
    body: dict[str, Any] = r.json()
    return body


@pytest.fixture(scope="module")
def full_stack(tmp_path_factory: pytest.TempPathFactory, sim: dict[str, Any]) -> Iterator[Any]:
    root = tmp_path_factory.mktemp("svc-full")
    bucket = f"hdmap-test-{os.getpid()}"
    with moto_server() as s3, fresh_pg(ADMIN_URL) as pg:
        open_store(pg).import_objects(map_objects(sim["survey"]))
        env = {"HDMAP_MAP_URL": pg, "HDMAP_REDIS_URL": "redis://127.0.0.1:6379/12",
               "HDMAP_S3_ENDPOINT_URL": s3, "HDMAP_S3_BUCKET": bucket,
               "AWS_ACCESS_KEY_ID": "test", "AWS_SECRET_ACCESS_KEY": "test"}
        subprocess.run(["redis-cli", "-n", "12", "flushdb"], check=False,
                       capture_output=True)
        with stack(root, env) as s:
            s.pg, s.s3, s.bucket = pg, s3, bucket  # type: ignore[attr-defined]
            yield s


def _revisions(pg: str) -> int:
    with make_engine(pg).connect() as c:
        return int(c.execute(text("SELECT count(*) FROM map_revisions")).scalar_one())


def test_tus_upload_cut_half_way_resumes_and_the_job_runs(full_stack: Any,
                                                          sim: dict[str, Any]) -> None:
    s = full_stack
    key = s.key("device", "phone-a")
    proxy = CuttingProxy(int(s.url.rsplit(":", 1)[1]))
    size = sim["zip"].stat().st_size
    try:
        url = tus_upload(s.url, key, sim["zip"], sim["sid"], chunk=size, proxy=proxy,
                         cut_at=size // 2)
    finally:
        proxy.close()
    assert proxy.cuts == 1  # the link really dropped mid-PATCH
    up = job_of(s, url, key)
    assert up["state"] == "completed" and up["offset"] == size
    job = s.wait_job(up["job_id"])
    assert job["state"] == "succeeded", (job, s.logs())
    assert job["result"]["applied"] is True and job["counts"]["keyframes"] > 20
    assert {"validating", "perceiving", "mapping"} <= set(job["timings"])
    assert _revisions(s.pg) == 1  # applied once
    obj = boto3.client("s3", endpoint_url=s.s3, aws_access_key_id="test",
                       aws_secret_access_key="test", region_name="us-east-1")
    with s.client() as c:
        bundle_key = c.get(f"/sessions/{sim['sid']}").json()
    stored = obj.list_objects_v2(Bucket=s.bucket, Prefix=f"bundles/{sim['sid']}/")["Contents"]
    assert len(stored) == 1 and stored[0]["Size"] == size
    assert bundle_key["sha256"] == sha256(sim["zip"])

    # the same bundle again: no bytes sent, the same session and job, still one application
    again = tus_upload(s.url, key, sim["zip"], sim["sid"], chunk=size)
    assert job_of(s, again, key)["job_id"] == up["job_id"]
    r = httpx.post(f"{s.url}/v1/bundles", params={"session_id": sim["sid"]},
                   content=sim["zip"].read_bytes(), headers={"Authorization": f"Bearer {key}"})
    assert r.status_code == 200 and r.json()["job_id"] == up["job_id"] and not r.json()["created"]
    assert _revisions(s.pg) == 1

    # the same session id with other bytes is a conflict with its code
    other = sim["zip"].with_name("other.zip")
    shutil.copy(sim["zip"], other)
    with zipfile.ZipFile(other, "a") as z:
        z.writestr("notes.txt", "another recording")
    r = httpx.post(f"{s.url}/v1/uploads", headers={
        "Authorization": f"Bearer {key}", "Tus-Resumable": "1.0.0",
        "Upload-Length": str(other.stat().st_size),
        "Upload-Metadata": f"session_id {base64.b64encode(sim['sid'].encode()).decode()},"
                           f"sha256 {base64.b64encode(sha256(other).encode()).decode()}"})
    assert r.status_code == 409 and r.json()["code"] == "session.conflict"
    assert r.headers["content-type"].startswith("application/problem+json")


def test_large_upload_in_s3_parts_survives_two_cuts_and_a_bad_bundle_fails(
        full_stack: Any, tmp_path: Path) -> None:
    """12 MiB through 5 MiB S3 parts, cut twice; the stored object is the bytes sent; the
    bundle (an unknown file inside) fails validation with its code, the map unchanged."""
    s = full_stack
    src = tmp_path / "big"
    shutil.copytree(EXAMPLE, src)
    m = json.loads((src / "manifest.json").read_text())
    m["session_id"] = "0b190000-0000-4000-8000-000000000001"
    (src / "manifest.json").write_text(json.dumps(m))
    (src / "padding.bin").write_bytes(os.urandom(12 << 20))
    sid = "0b190000-0000-4000-8000-000000000001"
    z = Path(shutil.make_archive(str(tmp_path / sid), "zip", src))
    size = z.stat().st_size
    key = s.key("device", "phone-b")
    proxy = CuttingProxy(int(s.url.rsplit(":", 1)[1]))
    try:
        from hdmap.client import Uploader

        os.environ["HDMAP_CLIENT_STATE"] = str(tmp_path / "state")
        u = Uploader(f"http://127.0.0.1:{proxy.port}", key, chunk_bytes=4 << 20)
        proxy.cut_after(3 << 20)
        first: dict[str, Any] = {}

        def progress(done: int, total: int) -> None:
            if done > (6 << 20) and not first:
                first["at"] = done
                proxy.cut_after(2 << 20)

        res = u.upload(z, progress)
    finally:
        proxy.close()
    assert proxy.cuts == 2
    obj = boto3.client("s3", endpoint_url=s.s3, aws_access_key_id="test",
                       aws_secret_access_key="test", region_name="us-east-1")
    head = obj.head_object(Bucket=s.bucket, Key=f"bundles/0b190000-0000-4000-8000-000000000001/"
                           f"{res['upload_url'].rsplit('/', 1)[1]}.zip")
    parts = int(head["ETag"].strip('"').rsplit("-", 1)[1])  # an S3 multipart ETag ends -N
    assert head["ContentLength"] == size and parts >= 2
    body = obj.get_object(Bucket=s.bucket, Key=f"bundles/0b190000-0000-4000-8000-000000000001/"
                          f"{res['upload_url'].rsplit('/', 1)[1]}.zip")["Body"].read()
    assert hashlib.sha256(body).hexdigest() == sha256(z)
    before = _revisions(s.pg)
    job = s.wait_job(res["job_id"])
    assert job["state"] == "failed" and job["error"]["code"] == "bundle.unknown_file", job
    assert any(p["code"] == "bundle.unknown_file" for p in job["error"]["problems"])
    assert _revisions(s.pg) == before


def test_bad_input_gets_its_code_and_changes_nothing(full_stack: Any, tmp_path: Path) -> None:
    s = full_stack
    key = s.key("device", "phone-c")
    h = {"Authorization": f"Bearer {key}"}
    before = _revisions(s.pg)
    r = httpx.post(f"{s.url}/v1/bundles", params={"session_id": "junk-1"},
                   content=b"not a zip at all", headers=h)
    assert r.status_code == 422 and r.json()["code"] == "zip.bad_zip", r.text
    bad = bad_gnss_bundle(tmp_path)
    r = httpx.post(f"{s.url}/v1/bundles", params={"session_id": BAD_SID, "sha256": sha256(bad)},
                   content=bad.read_bytes(), headers=h)
    assert r.status_code == 201, r.text
    job = s.wait_job(r.json()["job_id"])
    assert job["state"] == "failed" and job["error"]["code"] == "gnss.non_monotonic_time"
    assert job["attempts"] == 1  # the user's problem is not retried
    r = httpx.post(f"{s.url}/v1/bundles", params={"session_id": "x", "sha256": "0" * 64},
                   content=bad.read_bytes(), headers=h)
    assert r.status_code == 422 and r.json()["code"] == "upload.sha256_mismatch"
    assert _revisions(s.pg) == before
    # tus protocol errors carry codes too
    r = httpx.post(f"{s.url}/v1/uploads", headers={**h, "Upload-Length": "10"})
    assert r.status_code == 412 and r.json()["code"] == "tus.version"
    r = httpx.post(f"{s.url}/v1/uploads", headers={**h, "Tus-Resumable": "1.0.0",
                                                   "Upload-Length": str(1 << 50)})
    assert r.status_code == 413 and r.json()["code"] == "upload.too_large"
    opts = httpx.options(f"{s.url}/v1/uploads")
    assert opts.status_code == 204 and "checksum" in opts.headers["Tus-Extension"]
    assert "sha1" in opts.headers["Tus-Checksum-Algorithm"]


def test_embedded_default_with_hdmap_upload_killed_and_restarted(
        tmp_path: Path, sim: dict[str, Any]) -> None:
    """No HDMAP_* URLs: SQLite map, local blobs, SQLite broker. ``hdmap upload`` is killed
    mid-upload (a slow link), restarted, resumes the same upload and follows the job."""
    data = tmp_path / "data"
    with stack(data) as s:
        open_store(str(data / "map.sqlite")).import_objects(map_objects(sim["survey"]))
        key = s.key("device", "phone-e")
        proxy = CuttingProxy(int(s.url.rsplit(":", 1)[1]))
        proxy.delay_s = 0.02  # about 3 MB/s: the upload takes a second or two
        env = {**s.env, "HDMAP_CLIENT_STATE": str(tmp_path / "state")}
        args = [*HDMAP, "upload", str(sim["dir"]), "--api", f"http://127.0.0.1:{proxy.port}",
                "--key", key, "--chunk-mb", "0.25", "--json"]
        first = subprocess.Popen(args, env=env, cwd=REPO, stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE)
        db = data / "service.sqlite"
        deadline = time.monotonic() + 60
        offset = 0
        while time.monotonic() < deadline and offset == 0:
            time.sleep(0.1)
            if db.exists():
                with sqlite3.connect(db) as c:
                    row = c.execute("SELECT max(\"offset\") FROM uploads").fetchone()
                offset = int(row[0] or 0)
        first.send_signal(signal.SIGKILL)
        first.wait()
        assert offset > 0
        proxy.delay_s = 0.0
        done = subprocess.run(args, env=env, cwd=REPO, capture_output=True, timeout=300)
        proxy.close()
        assert done.returncode == 0, (done.stdout, done.stderr, s.logs())
        out = json.loads(done.stdout)["uploads"][0]
        assert out["job"]["state"] == "succeeded" and out["job"]["result"]["applied"]
        with sqlite3.connect(db) as c:
            assert c.execute("SELECT count(*) FROM uploads").fetchone()[0] == 1  # resumed
        with sqlite3.connect(data / "map.sqlite") as c:
            assert c.execute("SELECT count(*) FROM map_revisions").fetchone()[0] == 1
        assert (data / "blobs" / "perceived" / f"{sim['sid']}.npz").exists()
