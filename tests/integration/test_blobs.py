"""Object storage over HTTP against moto's S3 server, and the local directory backend:
streaming multipart transfers, checksums, missing keys, bad keys, an unreachable endpoint."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
import tracemalloc
import urllib.request
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from hdmap.errors import InfraError
from hdmap.store.blobs import BlobStore, LocalBlobStore, S3BlobStore, sha256_file


@pytest.fixture(scope="module")
def s3_endpoint() -> Iterator[str]:
    """moto's S3 server in its own process (so its memory is not ours), over HTTP."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p",
                             str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    try:
        for _ in range(100):
            try:
                urllib.request.urlopen(url + "/moto-api/", timeout=1)
                break
            except OSError:
                time.sleep(0.1)
        else:
            pytest.fail("moto server did not start")
        yield url
    finally:
        proc.terminate()
        proc.wait(timeout=10)


@pytest.fixture(params=["s3", "local"])
def blobs(request: pytest.FixtureRequest, tmp_path: Path) -> BlobStore:
    if request.param == "local":
        return LocalBlobStore(tmp_path / "objects")
    s3 = S3BlobStore(f"bundles-{uuid.uuid4().hex[:8]}", request.getfixturevalue("s3_endpoint"),
                     access_key="test", secret_key="test", multipart_mb=5)
    s3.ensure_bucket()
    return s3


def _big(path: Path, mb: int) -> Path:
    with path.open("wb") as f:
        for _ in range(mb):
            f.write(os.urandom(1024 * 1024))
    return path


def test_round_trip_streams_without_holding_the_file(blobs: BlobStore, tmp_path: Path) -> None:
    src = _big(tmp_path / "bundle.zip", 24)
    tracemalloc.start()
    digest = blobs.put_file("sessions/abc/bundle.zip", src)
    _, peak_up = tracemalloc.get_traced_memory()
    tracemalloc.reset_peak()
    out = tmp_path / "back.zip"
    blobs.get_file("sessions/abc/bundle.zip", out)
    _, peak_down = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert digest == sha256_file(src) == sha256_file(out)
    assert max(peak_up, peak_down) < 16 * 1024 * 1024  # well under the 24 MB bundle
    assert blobs.exists("sessions/abc/bundle.zip")
    blobs.delete("sessions/abc/bundle.zip")
    assert not blobs.exists("sessions/abc/bundle.zip")


def test_multipart_upload_is_used(s3_endpoint: str, tmp_path: Path) -> None:
    s3 = S3BlobStore("multipart", s3_endpoint, access_key="t", secret_key="t", multipart_mb=5)
    s3.ensure_bucket()
    s3.put_file("k", _big(tmp_path / "f", 12))
    head = s3.client.head_object(Bucket="multipart", Key="k")
    assert head["ETag"].strip('"').endswith("-3")  # three parts of 5, 5 and 2 MB
    assert head["Metadata"]["sha256"] == sha256_file(tmp_path / "f")


def test_missing_and_bad_keys(blobs: BlobStore, tmp_path: Path) -> None:
    with pytest.raises(KeyError):
        blobs.get_file("nope", tmp_path / "x")
    for bad in ("../etc/passwd", "/abs", "a//b", ""):
        with pytest.raises(ValueError, match="invalid object key"):
            blobs.put_file(bad, _big(tmp_path / "f", 1))


def test_unreachable_endpoint_is_ours_to_retry(tmp_path: Path) -> None:
    s3 = S3BlobStore("b", "http://127.0.0.1:9", access_key="t", secret_key="t",
                     timeout_s=1.0, retries=1)
    with pytest.raises(InfraError, match="object storage unavailable"):
        s3.put_file("k", _big(tmp_path / "f", 1))


def test_list_keys_names_what_is_under_a_prefix_with_its_time(blobs: BlobStore) -> None:
    """What the evidence reaper lists (``evidence/``): every key under the prefix, none
    beside it, each with its last-modified time (Unix s)."""
    import time

    before = time.time() - 5
    names = [f"evidence/s{i % 3}/crop-{i}.jpg" for i in range(7)]
    for n in [*names, "evidence-not/x.jpg", "perceived/s0.npz"]:
        blobs.put_bytes(n, b"\xff\xd8\xff")
    listed = dict(blobs.list_keys("evidence/"))
    assert sorted(listed) == sorted(names)
    assert all(before <= t <= time.time() + 5 for t in listed.values())
    assert dict(blobs.list_keys("evidence/s1/")).keys() == {n for n in names if "/s1/" in n}
    assert list(blobs.list_keys("nothing/")) == []


def test_delete_many_removes_those_keys_only_in_batches(blobs: BlobStore) -> None:
    """What the evidence reaper deletes a session with: 1100 keys (two DeleteObjects
    requests on S3) and a missing one, none beside them; a listing comes one session's keys
    together, in key order."""
    names = [f"evidence/s1/crop-{i}.jpg" for i in range(1100)]
    kept = ["evidence/s0/view-0.jpg", "evidence/s2/index.json", "evidence/s1x/crop-0.jpg"]
    for n in [*names, *kept]:
        blobs.put_bytes(n, b"\xff\xd8\xff")
    listed = [k for k, _ in blobs.list_keys("evidence/")]
    assert listed == sorted(listed, key=lambda k: k.split("/"))  # folder by folder
    sessions = [k.split("/")[1] for k in listed]
    assert [s for i, s in enumerate(sessions) if i == 0 or sessions[i - 1] != s] == [
        "s0", "s1", "s1x", "s2"]  # each session's keys together
    assert blobs.delete_many([*names, "evidence/s1/nosuch.jpg"]) == 1101
    assert sorted(k for k, _ in blobs.list_keys("evidence/")) == sorted(kept)
    assert blobs.delete_many([]) == 0
    for n in kept:
        assert blobs.get_bytes(n) == b"\xff\xd8\xff"
