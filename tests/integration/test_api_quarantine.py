"""A quarantined session through a real ``hdmap serve`` over PostGIS: the session check's
verdict (hdmap.mapping.session_check) as the mapping stage records it on the job
(``result_dict``) shows on the job, in ``/v1/ops`` (sessions quarantined and why) and on the
session's feature in the ``sessions`` collection, which the viewer shows."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import datetime

import pytest
from sqlalchemy import create_engine, insert

from hdmap.mapping.existence import DetectionModel, Pass
from hdmap.mapping.session_check import BLIND, Faced, check_session
from hdmap.mapping.types import DEFAULT_MATCH_M
from hdmap.pipeline.run import SessionResult
from hdmap.service.process import result_dict
from hdmap.store.schema import JobRow, SessionRow
from tests.integration.api_server import Server, serve

CLOSE = Pass(range_m=(18.0, 16.0, 14.0, 12.0, 10.0, 9.0, 8.0), off_axis_rad=(0.1,) * 7)


@pytest.fixture(scope="module")
def server(pg_url: str) -> Iterator[Server]:
    with serve(pg_url) as s:
        check = check_session("drive-blind", [Faced("post", CLOSE, False)] * 25, [], [],
                              DetectionModel(), DEFAULT_MATCH_M)
        assert check.code == BLIND
        result = result_dict(SessionResult("drive-blind", True, [], [], [], {}, {}, [], check))
        now = datetime.now().astimezone()
        eng = create_engine(pg_url)
        with eng.begin() as c:
            c.execute(insert(JobRow.__table__).values(
                job_id="job-blind", session_id="drive-blind", device_id="dev-c",
                state="succeeded", progress=1.0, attempts=1, timings={}, counts={},
                result=result, created_at=now, updated_at=now, finished_at=now))
            c.execute(insert(SessionRow.__table__).values(
                session_id="drive-blind", device_id="dev-c", bundle_key="bundles/b.zip",
                sha256="0" * 64, bytes=1, job_id="job-blind", t_start_ns=10**18,
                t_end_ns=10**18 + 10**9, trajectory=[], created_at=now))
        eng.dispose()
        yield s


def test_the_job_carries_the_quarantine_code(server: Server) -> None:
    job = server.json("/v1/jobs/job-blind")
    assert job["state"] == "succeeded"
    assert job["quarantine"]["code"] == BLIND
    assert "0 of the 25" in job["quarantine"]["message"]
    assert job["result"]["session_check"]["faced"] == 25
    assert job["result"]["session_check"]["hits"] == 0


def test_ops_lists_the_quarantined_sessions_and_why(server: Server) -> None:
    q = server.json("/v1/ops")["quarantined_sessions"]
    assert q["count"] == 1 and q["by_code"] == {BLIND: 1}
    (one,) = q["sessions"]
    assert one["session_id"] == "drive-blind" and one["job_id"] == "job-blind"
    assert one["device_id"] == "dev-c" and one["code"] == BLIND and one["message"]


def test_the_sessions_collection_flags_it(server: Server) -> None:
    f = server.json("/v1/collections/sessions/items/drive-blind")
    assert f["properties"]["quarantine"]["code"] == BLIND
    assert server.json("/v1/collections/sessions/items/drive-1")["properties"][
        "quarantine"] is None
