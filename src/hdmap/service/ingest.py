"""A finished upload becomes a session and a job: the quick checks (zip safety, manifest), one
transaction writing the session row and its job, and the job published after the commit.

The same session id with the same sha256 again is the same session (its job is returned);
with another sha256 it is a conflict. The full validation runs in the worker (``validating``).
"""

from __future__ import annotations

import os
import re
import stat
import zipfile
from dataclasses import dataclass
from typing import TYPE_CHECKING, BinaryIO, Protocol

from sqlalchemy.exc import IntegrityError

from hdmap.bundle.fs import ZIP_ERRORS, Limits, unsafe_name
from hdmap.bundle.jsonparts import parse_json
from hdmap.bundle.textcheck import checked_text
from hdmap.bundle.zipread import InflateBudget, inflation_problems, read_member
from hdmap.errors import BundleError, Problem, RequestError
from hdmap.service.db import transaction
from hdmap.service.jobs import Job, JobStore
from hdmap.service.keys import Principal
from hdmap.service.sessions import SessionInfo, SessionStore

if TYPE_CHECKING:
    from sqlalchemy import Engine

    from hdmap.bundle.open import ReadOptions
    from hdmap.config import Settings
    from hdmap.service.queue import JobQueue
    from hdmap.store.blobs import BlobStore

SESSION_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
SHA256 = re.compile(r"^[0-9a-f]{64}$")
MAX_MEMBERS = 200_000
MAX_MANIFEST_BYTES = 1 << 20


class IngestContext(Protocol):
    """What an upload needs of the process's :class:`hdmap.service.context.AppContext` (which
    builds the upload service: it passes itself as this, so no module here imports it)."""

    @property
    def settings(self) -> Settings: ...
    @property
    def read_options(self) -> ReadOptions: ...
    @property
    def engine(self) -> Engine: ...
    @property
    def jobs(self) -> JobStore: ...
    @property
    def sessions(self) -> SessionStore: ...
    @property
    def blobs(self) -> BlobStore: ...
    @property
    def queue(self) -> JobQueue: ...


@dataclass(frozen=True, slots=True)
class Ingested:
    session: SessionInfo
    job: Job
    created: bool  # False: this session id and sha256 had been uploaded before


def check_ids(session_id: str, sha256: str) -> None:
    if not SESSION_ID.fullmatch(session_id or ""):  # match() takes a trailing newline
        raise RequestError(400, "upload.bad_session_id", "the session id must be 1-64 letters, "
                           "digits, '.', '_' or '-' (the manifest's session_id)")
    if not SHA256.fullmatch(sha256 or ""):
        raise RequestError(400, "upload.bad_sha256", "sha256 must be the bundle's SHA-256 as "
                           "64 lowercase hex digits")


def bundle_key(session_id: str, name: str) -> str:
    """Where an uploaded bundle is kept in the blob store (tus and one-shot alike)."""
    return f"bundles/{session_id}/{name}.zip"


def checked_bundle(reader: BinaryIO, limits: Limits, session_id: str) -> None:
    """:func:`quick_check`, its refusal as the uploader's ``422`` (what to fix, the
    problems)."""
    try:
        quick_check(reader, limits, session_id)
    except BundleError as exc:
        raise RequestError(422, exc.code, "the bundle cannot be processed: "
                           + "; ".join(p.message for p in exc.problems[:5]),
                           problems=exc.problems_dict()) from exc


def device_of(p: Principal) -> str:
    return p.device_id or f"{p.role}:{p.key_id}"


def quick_check(reader: BinaryIO, limits: Limits, session_id: str) -> dict[str, object]:
    """Zip safety and the manifest, read from ``reader`` without extracting anything; raises
    :class:`BundleError` (the worker's ``validating`` stage checks everything else)."""
    try:
        zf = zipfile.ZipFile(reader)
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise BundleError(Problem("zip.bad_zip", f"not a readable zip archive ({exc})",
                                  hint="zip the bundle directory and upload it again")) from exc
    with zf:
        infos = zf.infolist()
        if len(infos) > min(MAX_MEMBERS, limits.max_entries):
            raise BundleError(Problem("zip.too_many_entries", f"{len(infos)} entries, over "
                                      f"the limit of {min(MAX_MEMBERS, limits.max_entries)}",
                                      hint="split the recording into shorter sessions"))
        problems: list[Problem] = []
        for i in infos:
            name = i.filename.replace("\\", "/")
            if unsafe_name(i.filename):
                problems.append(Problem("zip.unsafe_path", f"entry {name[:200]!r} points "
                                        "outside the bundle", hint="zip the bundle with paths "
                                        "relative to its root"))
            if stat.S_ISLNK(i.external_attr >> 16):
                problems.append(Problem("zip.link", f"entry {name[:200]!r} is a symbolic link",
                                        hint="store files themselves, not links"))
        problems += inflation_problems(infos, reader.seek(0, os.SEEK_END), limits.max_zip_ratio,
                                       limits.max_uncompressed_bytes)
        if problems:
            raise BundleError(problems[:50])
        names = [i.filename for i in infos if not i.is_dir()]
        manifest = next((n for n in names if n == "manifest.json" or (
            n.count("/") == 1 and n.endswith("/manifest.json"))), None)
        if manifest is None:
            raise BundleError(Problem("bundle.missing_file", "no manifest.json",
                                      file="manifest.json", hint="every bundle starts with "
                                      "its manifest; see docs/bundle-format.md"))
        if zf.getinfo(manifest).file_size > MAX_MANIFEST_BYTES:
            raise BundleError(Problem("manifest.too_large", "manifest.json is over 1 MiB",
                                      file="manifest.json", hint="the manifest holds metadata "
                                      "only"))
        try:  # inflated as a stream, never past its declared size (a bomb stops at 1 MiB)
            data = read_member(zf, zf.getinfo(manifest), InflateBudget(MAX_MANIFEST_BYTES))
        except ZIP_ERRORS as exc:
            raise BundleError(Problem("zip.bad_member", f"manifest.json cannot be read: {exc}",
                                      file="manifest.json",
                                      hint="zip the bundle again")) from exc
    # the same checks as the worker's validation: text first (empty, UTF-16, ...), then JSON
    doc = parse_json(checked_text(data, "manifest.json"), "manifest.json", "manifest")
    declared = str(doc.get("session_id", ""))
    if declared and declared != session_id:
        raise BundleError(Problem("upload.session_mismatch", f"the manifest names session "
                                  f"{declared[:80]!r}, the upload {session_id!r}",
                                  file="manifest.json", hint="upload with the manifest's "
                                  "session_id"))
    return doc


def register(ctx: IngestContext, principal: Principal, session_id: str, sha256: str, size: int,
             bundle_key: str) -> Ingested:
    """Write the session and its job in one transaction (or find them, for the same bytes
    again), then publish the job. A conflicting session id is ``409 session.conflict``."""
    device = device_of(principal)

    def run(c: object) -> tuple[SessionInfo, Job, bool]:
        from sqlalchemy import Connection

        assert isinstance(c, Connection)
        existing = SessionStore.get_in(c, session_id)
        if existing is not None:
            _same_or_conflict(existing, sha256, device, principal)
            job = JobStore._get(c, existing.job_id or "")
            assert job is not None
            return existing, job, False
        job_id = JobStore.insert(c, session_id, device)
        SessionStore.insert(c, session_id, device, principal.key_id, bundle_key, sha256, size,
                            job_id)
        found = SessionStore.get_in(c, session_id)
        job = JobStore._get(c, job_id)
        assert found is not None and job is not None
        return found, job, True

    try:
        session, job, created = transaction(ctx.engine, run)
    except IntegrityError:  # the same session completed concurrently: now it exists
        session, job, created = transaction(ctx.engine, run)
    if created:
        ctx.queue.publish(job.job_id, "perception")
    elif session.bundle_key != bundle_key:
        ctx.blobs.delete(bundle_key)  # the same bytes again: keep one copy
    job = ctx.jobs.get(job.job_id) or job
    return Ingested(session, job, created)


def existing_session(ctx: IngestContext, principal: Principal, session_id: str,
                     sha256: str) -> Ingested | None:
    """The session already uploaded under this id with these bytes (None if there is none;
    409 if the id is taken by other bytes or another device)."""
    s = ctx.sessions.get(session_id)
    if s is None:
        return None
    _same_or_conflict(s, sha256, device_of(principal), principal)
    job = ctx.jobs.get(s.job_id or "")
    assert job is not None
    return Ingested(s, job, False)


def _same_or_conflict(s: SessionInfo, sha256: str, device: str, p: Principal) -> None:
    if s.sha256 != sha256:
        raise RequestError(409, "session.conflict", f"session {s.session_id} was uploaded "
                           "before with other bytes (another sha256); a session id names one "
                           "recording", session_id=s.session_id)
    if p.role == "device" and s.device_id != device:
        raise RequestError(409, "session.conflict", f"session {s.session_id} belongs to "
                           "another device", session_id=s.session_id)
