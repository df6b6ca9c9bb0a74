"""Zip bombs against a real ``hdmap serve`` (issue 29): the API process's peak resident memory
(``VmHWM`` from ``/proc``) before and after each hostile request, through the one-shot and
the tus path, and the answer's status and code.

    .venv/bin/python scripts/bench_zipbomb.py [--json]

Cases: the example bundle whose ``manifest.json`` declares 600 bytes and inflates to 1 GiB
(1 MiB sent; ``zip.bad_member``), and the example bundle with 1,024 more entries of 1 MB of
zeros each (1 GiB inflated, 1 MiB sent; ``zip.bomb_ratio``). Exit 1 if any request grows the
peak by more than ``--max-growth-mb`` (100) or is answered otherwise.
"""

from __future__ import annotations

import argparse
import base64
import hashlib
import json
import shutil
import sys
import tempfile
import zlib
from pathlib import Path
from typing import Any

import httpx

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.conftest import EXAMPLE  # noqa: E402
from tests.integration.stack import Stack, stack  # noqa: E402
from tests.reliability.corpus import (  # noqa: E402
    RawEntry,
    _bundle_entries,
    raw_zip,
    zeros_deflated,
)


def peak_rss_mb(pid: int) -> float:
    """The process's peak resident set so far (``VmHWM``), MB."""
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmHWM for {pid}")


def bombs(out: Path, sid: str) -> dict[str, tuple[bytes, str]]:
    """name -> (zip bytes, the code it must be refused with); the manifest names ``sid``."""
    src = out / "bundle"
    shutil.copytree(EXAMPLE, src)
    m = json.loads((src / "manifest.json").read_text())
    m["session_id"] = sid
    (src / "manifest.json").write_text(json.dumps(m))
    entries = _bundle_entries(src)
    manifest = next(e for e in entries if e.name == b"manifest.json")
    liar = [RawEntry(e.name, zeros_deflated(1024), 600, manifest.crc, 8)
            if e.name == b"manifest.json" else e for e in entries]
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    one = c.compress(bytes(1_000_000)) + c.flush()
    many = [*entries, *[RawEntry(f"frames/zeros{i:04d}.bin".encode(), one, 1_000_000,
                                 zlib.crc32(bytes(1_000_000)), 8) for i in range(1024)]]
    return {"manifest_declares_600_b_inflates_to_1_gib":
            (raw_zip(out / "liar.zip", liar).read_bytes(), "zip.bad_member"),
            "1024_entries_of_1_mb_zeros":
            (raw_zip(out / "many.zip", many).read_bytes(), "zip.bomb_ratio")}


def _oneshot(s: Stack, key: str, sid: str, data: bytes) -> httpx.Response:
    return httpx.post(f"{s.url}/v1/bundles", params={"session_id": sid}, content=data,
                      headers={"Authorization": f"Bearer {key}",
                               "Content-Type": "application/zip"}, timeout=120)


def _tus(s: Stack, key: str, sid: str, data: bytes) -> httpx.Response:
    sha = hashlib.sha256(data).hexdigest()
    meta = ",".join(f"{k} {base64.b64encode(v.encode()).decode()}"
                    for k, v in (("session_id", sid), ("sha256", sha)))
    h = {"Authorization": f"Bearer {key}", "Tus-Resumable": "1.0.0"}
    r = httpx.post(f"{s.url}/v1/uploads", headers={**h, "Upload-Length": str(len(data)),
                                                   "Upload-Metadata": meta}, timeout=60)
    r.raise_for_status()
    return httpx.patch(r.headers["Location"], content=data, timeout=120, headers={
        **h, "Upload-Offset": "0", "Content-Type": "application/offset+octet-stream"})


def run(work: Path) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    with stack(work / "data", workers=0) as s:
        assert s.api is not None
        pid = s.api.pid
        key = s.key("device", "bomber")
        for n, path in enumerate(("oneshot", "tus")):
            sid = f"b0b00000-0000-4000-8000-00000000000{n}"
            for name, (data, code) in bombs(work / f"z{n}", sid).items():
                before = peak_rss_mb(pid)
                r = (_oneshot if path == "oneshot" else _tus)(s, key, sid, data)
                after = peak_rss_mb(pid)
                got = r.json().get("code") if r.headers.get("content-type", "").startswith(
                    "application/problem+json") else None
                rows.append({"case": name, "path": path, "sent_mb": round(len(data) / 1e6, 2),
                             "status": r.status_code, "code": got, "expected": code,
                             "peak_before_mb": round(before, 1),
                             "peak_after_mb": round(after, 1),
                             "growth_mb": round(after - before, 1)})
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--max-growth-mb", type=float, default=100.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="hdmap-bomb-") as tmp:
        rows = run(Path(tmp))
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        print("| case | path | sent | answer | API peak RSS before -> after (growth) |")
        print("| --- | --- | --- | --- | --- |")
        for r in rows:
            print(f"| `{r['case']}` | {r['path']} | {r['sent_mb']} MB | {r['status']} "
                  f"`{r['code']}` | {r['peak_before_mb']} -> {r['peak_after_mb']} MB "
                  f"(+{r['growth_mb']}) |")
    bad = [r for r in rows if r["growth_mb"] > args.max_growth_mb or r["code"] != r["expected"]
           or r["status"] != 422]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
