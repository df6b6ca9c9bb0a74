"""The reference upload client (what ``hdmap upload`` runs; what mapillary_tools is for
Mapillary): zip a bundle directory reproducibly, upload it with tus, resume after a dropped
link or after being killed and restarted (the upload URL is kept in a state file keyed by
the bundle's sha256), retry with backoff min(2^n, 16) s, then follow the job to its end."""

from __future__ import annotations

import base64
import hashlib
import json
import os
import time
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx

from hdmap.hashing import sha256_of

TUS = {"Tus-Resumable": "1.0.0"}
TERMINAL = ("succeeded", "failed", "cancelled")
FIXED_TIME = (2020, 1, 1, 0, 0, 0)


class ClientError(Exception):
    """An upload that cannot go on: the server's problem code and detail."""

    def __init__(self, code: str, message: str) -> None:
        self.code = code
        super().__init__(message)


def state_dir() -> Path:
    d = Path(os.environ.get("HDMAP_CLIENT_STATE", Path.home() / ".cache" / "hdmap" / "uploads"))
    d.mkdir(parents=True, exist_ok=True)
    return d


def zip_bundle(path: Path, out_dir: Path) -> Path:
    """``path`` itself if it is a zip, else a reproducible zip of the directory (sorted
    names, fixed times: the same files give the same bytes, so a restart resumes)."""
    if path.is_file():
        return path
    if not (path / "manifest.json").is_file():
        raise ClientError("bundle.missing_file", f"{path} has no manifest.json: not a bundle")
    files = sorted(p for p in path.rglob("*") if p.is_file())
    h = hashlib.sha256()
    for f in files:
        st = f.stat()
        h.update(f"{f.relative_to(path)}:{st.st_size}:{st.st_mtime_ns}\n".encode())
    out = out_dir / f"{path.name}-{h.hexdigest()[:16]}.zip"
    if out.exists():
        return out
    tmp = out.with_suffix(".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for f in files:
            info = zipfile.ZipInfo(f.relative_to(path).as_posix(), FIXED_TIME)
            info.compress_type = zipfile.ZIP_STORED if f.suffix.lower() in (
                ".jpg", ".jpeg", ".png", ".mp4", ".webm") else zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            with f.open("rb") as src, z.open(info, "w") as dst:
                while chunk := src.read(1 << 20):
                    dst.write(chunk)
    tmp.replace(out)
    return out


def session_id_of(zip_path: Path) -> str:
    try:
        with zipfile.ZipFile(zip_path) as z:
            name = next((n for n in z.namelist() if n == "manifest.json"
                         or n.endswith("/manifest.json")), None)
            if name is None:
                raise ClientError("bundle.missing_file", f"{zip_path} has no manifest.json")
            doc = json.loads(z.read(name))
    except (zipfile.BadZipFile, json.JSONDecodeError, OSError) as exc:
        raise ClientError("bundle.unreadable", f"{zip_path}: {exc}") from exc
    sid = doc.get("session_id") if isinstance(doc, dict) else None
    if not isinstance(sid, str) or not sid:
        raise ClientError("manifest.missing_field", f"{zip_path}: manifest has no session_id")
    return sid


def _b64(s: str) -> str:
    return base64.b64encode(s.encode()).decode()


class Uploader:
    def __init__(self, api: str, key: str, chunk_bytes: int = 8 << 20, retries: int = 30,
                 timeout_s: float = 60.0) -> None:
        self.api = api.rstrip("/")
        if not self.api.endswith("/v1"):
            self.api += "/v1"
        self.http = httpx.Client(headers={"Authorization": f"Bearer {key}"},
                                 timeout=timeout_s)
        self.chunk, self.retries = chunk_bytes, retries

    # -- the retry loop: network errors and 5xx back off; 4xx are the caller's to handle
    def _call(self, method: str, url: str, **kw: Any) -> httpx.Response:
        r: httpx.Response | None = None
        for attempt in range(self.retries + 1):
            try:
                r = self.http.request(method, url, **kw)
            except httpx.TransportError:
                r = None
            if r is not None and ((r.status_code < 500 and r.status_code != 429)
                                  or attempt == self.retries):
                return r
            if r is None and attempt == self.retries:
                raise ClientError("network.unreachable", f"{method} {url}: the server did not "
                                  f"answer after {self.retries} retries")
            self._pause(attempt, r)
        raise AssertionError("unreachable")

    @staticmethod
    def _pause(attempt: int, r: httpx.Response | None) -> None:
        """Back off before retry ``attempt`` (0-based): the server's ``Retry-After`` when it
        gives one, else 1, 2, 4 ... 16 s."""
        after = r.headers.get("Retry-After", "") if r is not None else ""
        time.sleep(int(after) if after.isdigit() else min(2 ** attempt, 16))

    @staticmethod
    def _fail(r: httpx.Response) -> ClientError:
        try:
            doc = r.json()
        except (json.JSONDecodeError, ValueError):
            doc = {}
        return ClientError(str(doc.get("code", f"http.{r.status_code}")),
                           str(doc.get("detail", r.text[:300])))

    def upload(self, path: Path,
               progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
        """Upload one bundle; returns session_id, job_id, job_url, upload_url."""
        z = zip_bundle(path, state_dir())
        digest = sha256_of(z)
        sid = session_id_of(z)
        size = z.stat().st_size
        state_file = state_dir() / f"{digest}.json"
        url = json.loads(state_file.read_text())["url"] if state_file.exists() else None
        offset = None
        if url:
            r = self._call("HEAD", url, headers=TUS)
            offset = int(r.headers["Upload-Offset"]) if r.status_code == 200 else None
        if offset is None:
            meta = ",".join([f"session_id {_b64(sid)}", f"sha256 {_b64(digest)}",
                             f"filename {_b64(z.name)}"])
            r = self._call("POST", f"{self.api}/uploads", headers={
                **TUS, "Upload-Length": str(size), "Upload-Metadata": meta})
            if r.status_code != 201:
                raise self._fail(r)
            url = r.headers["Location"]
            state_file.write_text(json.dumps({"url": url, "bundle": str(path)}))
            offset = int(r.headers.get("Upload-Offset", "0"))
        assert url is not None
        headers: dict[str, str] = {}
        failures = 0  # PATCHes in a row that moved nothing: back off, and give up at retries
        with z.open("rb") as f:
            while True:
                if progress:
                    progress(offset, size)
                if offset >= size:
                    r = self._call("HEAD", url, headers=TUS)
                    if r.status_code != 200:
                        raise self._fail(r)
                    headers = dict(r.headers)
                    if "hdmap-job-id" in {k.lower() for k in headers}:
                        break
                    # every byte is there but the completion did not answer: ask again
                    r = self._call("PATCH", url, content=b"", headers={
                        **TUS, "Upload-Offset": str(offset),
                        "Content-Type": "application/offset+octet-stream"})
                    if r.status_code != 204:
                        raise self._fail(r)
                    headers = dict(r.headers)
                    break
                f.seek(offset)
                data = f.read(self.chunk)
                check = base64.b64encode(hashlib.sha256(data).digest()).decode()
                res: httpx.Response | None
                try:
                    res = self.http.patch(url, content=data, headers={
                        **TUS, "Upload-Offset": str(offset), "Upload-Checksum": f"sha256 {check}",
                        "Content-Type": "application/offset+octet-stream"})
                except httpx.TransportError:
                    res = None
                if res is not None and res.status_code == 204:
                    offset = int(res.headers["Upload-Offset"])
                    headers = dict(res.headers)
                    failures = 0
                    if offset >= size:
                        break
                    continue
                if res is not None and res.status_code < 500 and res.status_code not in (
                        409, 460, 429):
                    raise self._fail(res)
                h = self._call("HEAD", url, headers=TUS)  # resume from what arrived
                if h.status_code != 200:
                    raise self._fail(h)
                arrived = int(h.headers["Upload-Offset"])
                failures = 0 if arrived > offset else failures + 1
                offset = arrived
                if failures > self.retries:
                    what = "no answer" if res is None else f"HTTP {res.status_code}"
                    raise ClientError("upload.stalled", f"{failures} PATCHes in a row at byte "
                                      f"{offset} of {size} failed ({what} to the last); run "
                                      "the same command again later: it resumes from there")
                if failures:
                    self._pause(failures - 1, res)
        if progress:
            progress(size, size)
        low = {k.lower(): v for k, v in headers.items()}
        state_file.unlink(missing_ok=True)
        return {"bundle": str(path), "session_id": sid, "sha256": digest, "upload_url": url,
                "job_id": low.get("hdmap-job-id"), "job_url": low.get("hdmap-job-url")}

    def follow(self, job_url: str, timeout_s: float = 3600.0,
               progress: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
        """Poll the job until it ends (or ``timeout_s``); returns the job."""
        deadline = time.monotonic() + timeout_s
        delay = 0.5
        while True:
            r = self._call("GET", job_url)
            if r.status_code != 200:
                raise self._fail(r)
            job: dict[str, Any] = r.json()
            if progress:
                progress(job)
            if job["state"] in TERMINAL or time.monotonic() > deadline:
                return job
            time.sleep(delay)
            delay = min(delay * 1.5, 5.0)
