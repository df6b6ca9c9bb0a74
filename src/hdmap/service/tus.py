"""The tus 1.0.0 pieces of a resumable upload (:mod:`hdmap.service.uploads`): the version and
extensions we speak, an upload's row, the ``Upload-Metadata`` and ``Upload-Checksum``
headers, the running sha256 of each upload's bytes, and dropping a chunk that failed its
checksum."""

from __future__ import annotations

import base64
import hashlib
import os
import re
import threading
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from hdmap.errors import RequestError
from hdmap.service.db import as_utc

TUS_VERSION = "1.0.0"
TUS_EXTENSIONS = ("creation", "creation-with-upload", "termination", "checksum", "expiration")
CHECKSUM_ALGORITHMS = ("sha1", "sha256")
_META_KEY = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


@dataclass(slots=True)
class Upload:
    upload_id: str
    key_id: str | None
    device_id: str
    length: int
    offset: int
    stored: int
    meta: dict[str, Any]
    session_id: str
    sha256: str
    state: str  # uploading | completed | rejected | terminated | expired
    blob_key: str
    multipart_id: str | None
    parts: list[Any]
    job_id: str | None
    created_at: datetime
    updated_at: datetime
    expires_at: datetime

    @staticmethod
    def from_row(r: Any) -> Upload:
        m = dict(r._mapping)
        for k in ("created_at", "updated_at", "expires_at"):
            m[k] = as_utc(m[k])
        return Upload(**m)


def parse_metadata(header: str | None) -> dict[str, str]:
    """tus ``Upload-Metadata``: comma-separated ``key base64value`` pairs."""
    out: dict[str, str] = {}
    if not header:
        return out
    if len(header) > 8192:
        raise RequestError(400, "upload.bad_metadata", "Upload-Metadata is over 8 KiB")
    for item in header.split(","):
        parts = item.strip().split(" ")
        if not parts or not parts[0] or len(parts) > 2 or not _META_KEY.match(parts[0]):
            raise RequestError(400, "upload.bad_metadata", "Upload-Metadata must be "
                               "comma-separated 'key base64value' pairs with plain keys")
        try:
            value = base64.b64decode(parts[1], validate=True).decode() if len(parts) == 2 else ""
        except (ValueError, UnicodeDecodeError) as exc:
            raise RequestError(400, "upload.bad_metadata", f"the value of {parts[0]!r} is not "
                               "base64 of UTF-8 text") from exc
        out[parts[0]] = value
    return out


def parse_checksum(header: str | None) -> tuple[str, bytes] | None:
    if not header:
        return None
    algo, _, digest = header.strip().partition(" ")
    if algo not in CHECKSUM_ALGORITHMS:
        raise RequestError(400, "upload.bad_checksum_algorithm", f"checksum algorithm "
                           f"{algo[:20]!r} is not supported; use one of "
                           f"{', '.join(CHECKSUM_ALGORITHMS)}")
    try:
        return algo, base64.b64decode(digest, validate=True)
    except ValueError as exc:
        raise RequestError(400, "upload.bad_checksum", "Upload-Checksum must be "
                           "'<algorithm> <base64 digest>'") from exc


class RunningHashes:
    """Running sha256 per upload, for the bytes ``0..offset`` (this process only)."""

    def __init__(self) -> None:
        self._h: dict[str, tuple[int, Any]] = {}
        self._lock = threading.Lock()

    def at(self, upload_id: str, offset: int) -> Any | None:
        with self._lock:
            got = self._h.get(upload_id)
        if offset == 0:
            return hashlib.sha256()
        if got is None or got[0] != offset:
            return None
        return got[1]

    def put(self, upload_id: str, offset: int, h: Any | None) -> None:
        with self._lock:
            if h is None:
                self._h.pop(upload_id, None)
            else:
                self._h[upload_id] = (offset, h)


def truncate(path: Path, size: int) -> None:
    if path.exists():
        with path.open("r+b") as f:
            f.truncate(size)
            os.fsync(f.fileno())
