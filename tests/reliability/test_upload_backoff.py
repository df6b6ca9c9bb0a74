"""``hdmap upload``'s client against a server whose PATCHes fail (500s from a fault proxy in
front of a real ``hdmap serve``, HEAD still answering): it backs off 1, 2, 4 ... s between
the PATCHes that move nothing, gives up after its retries with ``upload.stalled`` and a
message that says to run it again, and the next run resumes from the server's offset."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from hdmap.client import ClientError, Uploader
from tests.conftest import EXAMPLE
from tests.integration.stack import stack
from tests.reliability.procs import FaultProxy

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]


def test_failing_patches_back_off_then_stall_then_resume(tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HDMAP_CLIENT_STATE", str(tmp_path / "state"))
    with stack(tmp_path / "data", workers=0) as s:
        key = s.key("device", "phone-b")
        proxy = FaultProxy(int(s.url.rsplit(":", 1)[1]))
        try:
            proxy.mode, proxy.methods = "error", {b"PATCH"}
            client = Uploader(proxy.url, key, chunk_bytes=4096, retries=3)
            t0 = time.monotonic()
            with pytest.raises(ClientError) as err:
                client.upload(EXAMPLE)
            waited = time.monotonic() - t0
            assert err.value.code == "upload.stalled"
            assert "run the same command again" in str(err.value)
            # 4 PATCHes in a row moved nothing: pauses of 1 + 2 + 4 s between them
            assert proxy.requests["error"] == 4
            assert 7.0 <= waited < 30.0, waited
            state = list((tmp_path / "state").glob("*.json"))
            assert len(state) == 1  # the upload's URL is kept for the next run
            url = json.loads(state[0].read_text())["url"]
            proxy.mode = "pass"
            out = Uploader(proxy.url, key, chunk_bytes=4096, retries=3).upload(EXAMPLE)
            assert out["upload_url"] == url  # the same upload, resumed
            assert out["job_id"]
        finally:
            proxy.close()
