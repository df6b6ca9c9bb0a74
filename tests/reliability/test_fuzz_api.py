"""API fuzzing with schemathesis (issue 17 item 2) against a real ``hdmap serve`` and the
OpenAPI document it serves at ``/v1/openapi.json``: every operation, with valid keys (an
admin key; a device key for the upload routes), positive and negative data. Zero server
errors, and every response conforms to the document: its status code is documented, its
content type is the documented one, its body fits the documented schema.

The schemathesis command line runs in a subprocess, bounded (``--max-examples``, a time
budget per run); its JSON report is kept under the test's temporary directory and its
output is shown on a failure.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from tests.integration.stack import Stack
from tests.reliability.conftest import schemathesis_exe

pytestmark = [pytest.mark.integration, pytest.mark.timeout(900)]
CHECKS = ("not_a_server_error,status_code_conformance,content_type_conformance,"
          "response_schema_conformance")
UPLOADS = r"^/v1/(uploads|bundles)"
MAX_EXAMPLES = 15


def _schemathesis(s: Stack, key: str, select: list[str],
                  out: Path) -> subprocess.CompletedProcess[str]:
    exe = schemathesis_exe()
    cmd = [exe, "run", f"{s.url}/v1/openapi.json", "--url", s.url,
           "-H", f"Authorization: Bearer {key}", "--checks", CHECKS,
           "--phases", "examples,coverage,fuzzing", "--mode", "all",
           "--max-examples", str(MAX_EXAMPLES), "--seed", "17", "--workers", "2",
           "--request-timeout", "30", "--generation-database", "none",
           "--suppress-health-check", "all", "--no-color", "--output-truncate", "false",
           "--report", "json", "--report-json-path", str(out), *select]
    env = {**os.environ, "SCHEMATHESIS_HOOKS": "tests.reliability.st_hooks",
           "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    return subprocess.run(cmd, capture_output=True, text=True, timeout=420, env=env,
                          cwd=out.parent)  # its .schemathesis/ cache goes there


def _assert_clean(r: subprocess.CompletedProcess[str], what: str) -> None:
    text = r.stdout + r.stderr
    assert r.returncode == 0, f"schemathesis found problems ({what}):\n{text[-12000:]}"
    print(f"\n{what}: " + "\n".join(line for line in text.splitlines()[-8:] if line.strip()))


def test_admin_routes_conform_and_never_fail(server: Stack, tmp_path: Path) -> None:
    r = _schemathesis(server, server.key("admin"), ["--exclude-path-regex", UPLOADS],
                      tmp_path / "admin.json")
    _assert_clean(r, "every route but uploads, admin key")


def test_upload_routes_conform_and_never_fail(server: Stack, tmp_path: Path) -> None:
    r = _schemathesis(server, server.key("device", "fuzz-phone"),
                      ["--include-path-regex", UPLOADS], tmp_path / "device.json")
    _assert_clean(r, "upload routes, device key")


def test_the_server_log_has_no_traceback(server: Stack) -> None:
    log = (server.data_dir / "api.log").read_text(errors="replace")
    assert "Traceback" not in log, log[-4000:]
