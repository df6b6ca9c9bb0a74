"""The OpenAPI document is complete enough for a generated client (issue 29 item 1):
schemathesis with every check it has (``--checks all``: server errors, status codes,
content types, response headers and schemas, negative data rejected, positive data accepted,
missing required headers, unsupported methods and their ``Allow``, ignored auth, ...)
against a real ``hdmap serve``, 0 failures. The statuses the protocols name beyond a check's
defaults (tus's 412, RFC 6585's 428) and the rules OpenAPI cannot state (a bbox's corners in
order, what an upload's bytes hold) are configured per operation in
``tests/reliability/schemathesis.toml``. Bounded: ``--max-examples``; both runs take about
40 s on two cores.

Also: ``Allow`` on ``OPTIONS`` and on a 405 lists every method of the path.
"""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import httpx
import pytest

from tests.integration.stack import Stack
from tests.reliability.conftest import schemathesis_exe

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]
HERE = Path(__file__).resolve().parent
CONFIG = HERE / "schemathesis.toml"
UPLOADS = r"^/v1/(uploads|bundles)"
MAX_EXAMPLES = 10


def schemathesis_command(s: Stack, key: str, select: list[str], out: Path) -> list[str]:
    exe = schemathesis_exe()
    return [exe, "--config-file", str(CONFIG), "run", f"{s.url}/v1/openapi.json",
            "--url", s.url, "-H", f"Authorization: Bearer {key}", "--checks", "all",
            "--mode", "all", "--max-examples", str(MAX_EXAMPLES), "--seed", "29",
            "--workers", "2", "--request-timeout", "30", "--generation-database", "none",
            "--suppress-health-check", "all", "--no-color", "--report", "json",
            "--report-json-path", str(out), *select]


def _run(s: Stack, key: str, select: list[str], out: Path) -> str:
    env = {**os.environ, "SCHEMATHESIS_HOOKS": "tests.reliability.st_hooks",
           "PYTHONPATH": str(HERE.parents[1])}
    r = subprocess.run(schemathesis_command(s, key, select, out), capture_output=True,
                       text=True, timeout=300, env=env, cwd=out.parent)
    text = r.stdout + r.stderr
    assert r.returncode == 0, f"schemathesis found problems:\n{text[-12000:]}"
    summary = re.search(r"(\d+) generated, (\d+) passed", text)
    assert summary, text[-4000:]
    assert int(summary[1]) > 100 and summary[1] == summary[2], text[-4000:]
    assert "failure" not in text.splitlines()[-1], text[-4000:]
    return text


def test_every_route_but_uploads_passes_all_checks(server: Stack, tmp_path: Path) -> None:
    text = _run(server, server.key("admin"), ["--exclude-path-regex", UPLOADS],
                tmp_path / "admin.json")
    tested = re.search(r"Tested: (\d+)", text)
    assert tested and int(tested[1]) >= 25, text[-4000:]  # the collections' items each


def test_upload_routes_pass_all_checks(server: Stack, tmp_path: Path) -> None:
    _run(server, server.key("device", "st-phone"), ["--include-path-regex", UPLOADS],
         tmp_path / "device.json")


def test_the_document_names_the_key_where_it_is_needed(server: Stack) -> None:
    doc = httpx.get(server.url + "/v1/openapi.json", timeout=30).json()
    schemes = doc["components"]["securitySchemes"]
    assert schemes["bearerKey"] == {**schemes["bearerKey"], "type": "http", "scheme": "bearer"}
    assert schemes["apiKeyHeader"]["name"] == "X-API-Key"
    open_ops = {(m, p) for p, ops in doc["paths"].items() for m, op in ops.items()
                if not op["security"]}
    assert open_ops == {("get", "/healthz"), ("get", "/readyz"), ("options", "/v1/uploads")}
    patch = doc["paths"]["/v1/uploads/{upload_id}"]["patch"]
    tus = next(q for q in patch["parameters"] if q["name"] == "tus-resumable")
    assert tus["required"] and tus["schema"]["enum"] == ["1.0.0"]
    cancel = doc["paths"]["/v1/jobs/{job_id}/cancel"]["post"]["responses"]["409"]
    assert cancel["content"]["application/problem+json"]["example"]["code"] == "job.finished"
    retry = doc["paths"]["/v1/jobs/{job_id}/retry"]["post"]["responses"]["409"]
    assert retry["content"]["application/problem+json"]["example"]["code"] == \
        "job.not_retryable"


@pytest.mark.parametrize(("path", "methods"), [
    ("/v1/keys", "GET, OPTIONS, POST"),
    ("/v1/uploads/abc", "DELETE, GET, HEAD, OPTIONS, PATCH"),
    ("/v1/uploads", "OPTIONS, POST"),
    ("/v1/review/proposals/1/accept", "OPTIONS, POST")])
def test_allow_lists_every_method_of_the_path(server: Stack, path: str, methods: str) -> None:
    r = httpx.options(server.url + path, timeout=30)
    assert r.status_code == 204 and r.headers["allow"] == methods, (r.status_code, r.headers)
    r = httpx.request("PUT", server.url + path, timeout=30)
    assert r.status_code == 405 and r.headers["allow"] == methods
    assert r.headers["content-type"].startswith("application/problem+json")
