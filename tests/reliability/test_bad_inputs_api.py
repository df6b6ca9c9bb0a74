"""The bad-input corpus through the HTTP API (issue 17 item 1), against real processes: an
``hdmap serve`` and one ``hdmap worker`` on the embedded default.

Every uploadable case goes through the one-shot ``POST /v1/bundles`` (directory cases zipped
here), a handful through tus as well. Each must be answered either at once with a 4xx and its
stable code (the quick checks: zip safety, the manifest) or with 201 and then a job that ends
``failed`` with the code (the worker's full validation). Zero 5xx, no traceback in any body or
in the server's and worker's logs, nothing written to the map (``map_revisions`` stays empty),
``/healthz`` answers after each case, no request over a minute, the server under 1 GB.

Each case gets its own session id: the manifest's id (the example bundle's, shared by every
case copied from it) is replaced in the bytes of ``manifest.json`` (UTF-8, UTF-16 and UTF-32
spellings), so the uploads do not conflict with each other (``409 session.conflict``).
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import sqlite3
import time
import uuid
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest

from tests.integration.stack import Stack, stack
from tests.reliability.corpus import Case, RawEntry, _deflated, make_corpus, raw_zip

pytestmark = [pytest.mark.integration, pytest.mark.timeout(900)]
EXAMPLE_SID = "5b0c8f9e-6f0e-4a53-9c1e-2f6d7f3b1a01"
MAX_S = 60.0
MAX_RSS_MB = 1024.0
#: what the API answers where ``hdmap validate`` gives another code, and why
API_CODE = {
    # Sensor Logger and GnssLogger exports have no manifest.json: an upload needs one
    **{n: "bundle.missing_file" for n in ("sensorlogger_no_location",
                                          "sensorlogger_no_orientation",
                                          "sensorlogger_header_only_location",
                                          "sensorlogger_zero_byte_location",
                                          "sensorlogger_utf16_location",
                                          "sensorlogger_binary_orientation",
                                          "sensorlogger_utf16_metadata",
                                          "sensorlogger_yaw_in_degrees",
                                          "sensorlogger_accel_in_g",
                                          "sensorlogger_gyro_in_deg_per_s",
                                          "sensorlogger_lat_91",
                                          "sensorlogger_lat_damaged_everywhere",
                                          "sensorlogger_times_in_1970")},
}
#: the cases that also go through tus (a client's usual road)
TUS = ("zip_slip", "zip_bomb", "manifest_invalid_json", "gnss_lat_91", "utf16_bom_gnss_csv",
       "png_decodes_to_24000x24000")


@dataclass(slots=True)
class Outcome:
    name: str
    expected: str
    status: int = 0
    code: str = ""
    codes: list[str] = field(default_factory=list)  # the answer's code and its problems'
    job_id: str = ""
    job_state: str = ""
    job_codes: list[str] = field(default_factory=list)
    seconds: float = 0.0
    traceback: bool = False
    healthy: bool = True


def _with_sid(data: bytes, sid: str) -> bytes:
    for enc in ("utf-8", "utf-16-le", "utf-16-be", "utf-32-le", "utf-32-be"):
        data = data.replace(EXAMPLE_SID.encode(enc), sid.encode(enc))
    return data


def _zip_dir(src: Path, out: Path, sid: str) -> Path:
    """``corpus.zip_dir`` with the manifest's session id replaced by ``sid``."""
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        for p in sorted(src.rglob("*")):
            if p.is_file():
                name = p.relative_to(src).as_posix()
                try:
                    name.encode("utf-8")
                except UnicodeEncodeError:
                    name = os.fsencode(name).decode("cp437")
                data = p.read_bytes()
                z.writestr(name, _with_sid(data, sid) if name.endswith("manifest.json")
                           else data)
    return out


def _rewrite_zip(src: Path, out: Path, sid: str) -> Path:
    """A raw corpus zip with its manifest's session id replaced, every other member's bytes
    and headers as they were (damaged CRCs, flags and methods included); a zip whose central
    directory cannot be read is copied as it is."""
    try:
        with zipfile.ZipFile(src) as z:
            infos = z.infolist()
    except (zipfile.BadZipFile, OSError, ValueError, EOFError):
        out.write_bytes(src.read_bytes())
        return out
    raw = src.read_bytes()
    if len(infos) > 1000 or not any(i.filename == "manifest.json" for i in infos):
        out.write_bytes(raw)
        return out
    entries = []
    for i in infos:
        at = i.header_offset
        n_name, n_extra = int.from_bytes(raw[at + 26:at + 28], "little"), int.from_bytes(
            raw[at + 28:at + 30], "little")
        payload = raw[at + 30 + n_name + n_extra: at + 30 + n_name + n_extra + i.compress_size]
        name = i.orig_filename.encode("utf-8" if i.flag_bits & 0x800 else "cp437",
                                      "surrogateescape")
        if i.filename == "manifest.json" and i.compress_type == 8 and not i.flag_bits & 1:
            import zlib

            try:
                text = zlib.decompressobj(-15).decompress(payload)
            except zlib.error:
                text = b""
            if zlib.crc32(text) == i.CRC:
                e = _deflated("manifest.json", _with_sid(text, sid))
                entries.append(e)
                continue
        entries.append(RawEntry(name, payload, i.file_size, i.CRC, i.compress_type,
                                i.flag_bits & ~0x800, (i.external_attr >> 16) or 0o100644))
    return raw_zip(out, entries)


def _payload(case: Case, zips: Path) -> tuple[bytes, str]:
    sid = str(uuid.uuid4())
    out = zips / f"{case.name}.zip"
    if case.path.is_dir():
        _zip_dir(case.path, out, sid)
    elif case.path.suffix == ".zip":
        _rewrite_zip(case.path, out, sid)
    else:
        out.write_bytes(case.path.read_bytes())
    return out.read_bytes(), sid


def _has_traceback(text: str) -> bool:
    return "Traceback (most recent call last)" in text or 'File "/' in text


def _healthy(s: Stack) -> bool:
    try:
        return httpx.get(s.url + "/healthz", timeout=10).status_code == 200
    except httpx.HTTPError:
        return False


def _tus(c: httpx.Client, data: bytes, sid: str) -> httpx.Response:
    """Create, then PATCH in two parts; the last answer (or the first refusal)."""
    def b64(v: str) -> str:
        return base64.b64encode(v.encode()).decode()
    meta = f"session_id {b64(sid)},sha256 {b64(hashlib.sha256(data).hexdigest())}," \
           f"filename {b64('bundle.zip')}"
    r = c.post("/uploads", headers={"Tus-Resumable": "1.0.0", "Upload-Length": str(len(data)),
                                    "Upload-Metadata": meta})
    if r.status_code != 201:
        return r
    url = r.headers["Location"]
    half = len(data) // 2
    for start, end in ((0, half), (half, len(data))):
        r = c.patch(url, content=data[start:end], headers={
            "Tus-Resumable": "1.0.0", "Upload-Offset": str(start),
            "Content-Type": "application/offset+octet-stream"})
        if r.status_code != 204:
            return r
    return r


def _send(s: Stack, c: httpx.Client, case: Case, zips: Path, tus: bool) -> Outcome:
    data, sid = _payload(case, zips)
    expected = API_CODE.get(case.name, case.expected_code)
    if case.path.is_file() and case.path.suffix != ".zip":
        expected = "zip.bad_zip"  # a bare log or text file: an upload is a zipped bundle
    out = Outcome(case.name + (":tus" if tus else ""), expected)
    t0 = time.monotonic()
    if tus:
        r = _tus(c, data, sid)
    else:
        r = c.post("/bundles", params={"session_id": sid,
                                        "sha256": hashlib.sha256(data).hexdigest()},
                   content=data, headers={"Content-Type": "application/zip"})
    out.seconds = round(time.monotonic() - t0, 3)
    out.status = r.status_code
    out.traceback = _has_traceback(r.text)
    if r.status_code >= 400:
        if r.headers.get("content-type", "").startswith("application/problem+json"):
            body = r.json()
            out.code = str(body.get("code", ""))
            out.codes = [out.code] + [str(p.get("code")) for p in body.get("problems") or []]
        else:
            out.code = "(not a problem)"
    elif tus:
        out.job_id = r.headers.get("Hdmap-Job-Id", "")
    else:
        out.job_id = str(r.json().get("job_id", ""))
    out.healthy = _healthy(s)
    return out


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Stack, list[Outcome]]]:
    root = tmp_path_factory.mktemp("api-corpus")
    # every case an upload can carry (not a FIFO, a device, a link, a missing path)
    cases = [c for c in make_corpus(root / "bad") if c.upload and c.path.exists()]
    zips = root / "zips"
    zips.mkdir()
    with stack(root / "svc", workers=1) as s:
        outcomes: list[Outcome] = []
        with s.client("device", "corpus-phone") as c:
            for case in cases:
                outcomes.append(_send(s, c, case, zips, tus=False))
                if case.name in TUS:
                    outcomes.append(_send(s, c, case, zips, tus=True))
        pending = {o.job_id: o for o in outcomes if o.job_id}
        deadline = time.monotonic() + 600
        with s.client("admin") as admin:
            while pending and time.monotonic() < deadline:
                page = admin.get("/jobs", params={"limit": 1000}).json()["jobs"]
                for job in page:
                    o = pending.get(job["job_id"])
                    if o is not None and job["state"] in ("succeeded", "failed", "cancelled"):
                        o.job_state = job["state"]
                        err = job.get("error") or {}
                        o.job_codes = [str(err.get("code", ""))] + [
                            str(p.get("code")) for p in err.get("problems") or []]
                        o.traceback = o.traceback or _has_traceback(json.dumps(job))
                        del pending[job["job_id"]]
                time.sleep(1.0)
        yield s, outcomes


def _faults(o: Outcome) -> list[str]:
    out = []
    if o.status >= 500:
        out.append(f"HTTP {o.status} {o.code}")
    if o.traceback:
        out.append("a traceback in the answer or the job")
    if not o.healthy:
        out.append("/healthz did not answer after it")
    if o.seconds > MAX_S:
        out.append(f"the request took {o.seconds} s")
    if 400 <= o.status < 500:
        if o.expected not in o.codes:
            out.append(f"HTTP {o.status} {o.code}, expected {o.expected}")
    elif o.status in (200, 201, 204):  # 204: tus' last PATCH
        if o.job_state != "failed":
            out.append(f"job {o.job_id} ended {o.job_state or 'not in time'}")
        elif o.expected not in o.job_codes:
            out.append(f"job failed with {o.job_codes}, expected {o.expected}")
    else:
        out.append(f"HTTP {o.status}")
    return out


def test_every_bad_upload_is_refused_with_its_code(run: tuple[Stack, list[Outcome]]) -> None:
    _, outcomes = run
    assert len(outcomes) >= 100
    failures = {o.name: f for o in outcomes if (f := _faults(o))}
    assert not failures, json.dumps(failures, indent=1)
    quick = sum(1 for o in outcomes if o.status >= 400)
    print(f"\n{len(outcomes)} bad uploads: {quick} refused at once, {len(outcomes) - quick} "
          f"by the worker; slowest request {max(o.seconds for o in outcomes):.2f} s")


def test_nothing_reached_the_map_no_traceback_no_key_in_the_logs(
        run: tuple[Stack, list[Outcome]]) -> None:
    s, _ = run
    if (s.data_dir / "map.sqlite").exists():
        with sqlite3.connect(s.data_dir / "map.sqlite") as db:
            assert db.execute("SELECT count(*) FROM map_revisions").fetchone() == (0,)
    for log in sorted(s.data_dir.glob("*.log")):
        text = log.read_text(errors="replace")
        assert "Traceback" not in text, f"{log.name}: {text[-3000:]}"
        for secret in s.keys.values():  # the worker's log as well as the server's
            assert secret not in text, log.name


def test_server_memory_stays_under_a_gigabyte(run: tuple[Stack, list[Outcome]]) -> None:
    s, _ = run
    assert s.api is not None
    status = Path(f"/proc/{s.api.pid}/status").read_text()
    peak_kb = int(next(line.split()[1] for line in status.splitlines()
                       if line.startswith("VmHWM:")))
    print(f"\nserver peak RSS {peak_kb / 1024:.0f} MB")
    assert peak_kb / 1024 < MAX_RSS_MB
