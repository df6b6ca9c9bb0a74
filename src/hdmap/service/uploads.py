"""Resumable uploads (tus 1.0.0: core, creation, creation-with-upload, checksum, termination,
expiration) into the blob store, never holding a bundle in memory.

Bytes of a PATCH stream into a spool file on disk; once the spool holds a full part
(``s3_multipart_mb``) it becomes the next part of the blob store's multipart upload (S3
multipart underneath; numbered part files for the local store) and the spool starts again.
The offset a ``HEAD`` reports is always ``stored`` (bytes in committed parts) plus the spool's
size, so an upload cut anywhere -- mid-request, between parts, with the server killed --
resumes from exactly the bytes that arrived. A PATCH with ``Upload-Checksum`` is verified
before its bytes count: a mismatch drops the chunk (``460``).

The bundle's sha256 is computed as the bytes arrive (in this process); when that running
hash is not at hand (the server restarted mid-upload), completion hashes the stored object
again. A finished upload is handed to :mod:`hdmap.service.ingest`.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import logging
import secrets
import time
from collections.abc import AsyncIterator, Iterator
from datetime import timedelta
from pathlib import Path

from anyio import to_thread
from sqlalchemy import insert, select, update

from hdmap.errors import RequestError
from hdmap.service.db import now, transaction
from hdmap.service.ingest import (
    IngestContext,
    Ingested,
    bundle_key,
    check_ids,
    checked_bundle,
    device_of,
    existing_session,
)
from hdmap.service.keys import Principal
from hdmap.service.tus import RunningHashes, Upload, truncate
from hdmap.store.schema import metadata

log = logging.getLogger("hdmap.uploads")


_T = metadata.tables["uploads"]


class UploadService:
    def __init__(self, ctx: IngestContext) -> None:
        self.ctx = ctx
        self.s = ctx.settings
        self.spool = ctx.settings.spool_dir()
        self.spool.mkdir(parents=True, exist_ok=True)
        self.part_bytes = ctx.settings.s3_multipart_mb * 1024 * 1024
        self.hashes = RunningHashes()

    # -- creation
    def create(self, principal: Principal, length: int | None,
               metadata: dict[str, str]) -> Upload:
        if length is None:
            raise RequestError(400, "upload.length_required", "send Upload-Length (deferred "
                               "length is not supported)")
        if length <= 0:  # tus allows 0; no bundle is empty, and nothing would finish it
            raise RequestError(400, "upload.bad_length", "Upload-Length must be the bundle's "
                               "size in bytes (> 0)")
        if length > self.s.max_bundle_bytes:
            raise RequestError(413, "upload.too_large", f"{length} bytes is over the limit of "
                               f"{self.s.max_bundle_bytes} bytes (Tus-Max-Size)",
                               headers={"Tus-Max-Size": str(self.s.max_bundle_bytes)})
        sid = metadata.get("session_id", "")
        sha = metadata.get("sha256", "").lower()
        check_ids(sid, sha)
        done = existing_session(self.ctx, principal, sid, sha)
        device = device_of(principal)
        if done is not None:  # the same bytes again: answer with a finished upload
            return self._finished_upload(principal, done, length, metadata)
        resumable = transaction(self.ctx.engine, lambda c: c.execute(select(_T).where(
            _T.c.session_id == sid, _T.c.sha256 == sha, _T.c.device_id == device,
            _T.c.state == "uploading", _T.c.length == length)).first())
        if resumable is not None:  # same session, same bytes: resume it (Mapillary's way)
            return Upload.from_row(resumable)
        upload_id = secrets.token_hex(16)
        blob_key = bundle_key(sid, upload_id)
        multipart = self.ctx.blobs.start_multipart(blob_key)
        t = now()
        transaction(self.ctx.engine, lambda c: c.execute(insert(_T).values(
            upload_id=upload_id, key_id=principal.key_id, device_id=device, length=length,
            offset=0, stored=0, meta=metadata, session_id=sid, sha256=sha, state="uploading",
            blob_key=blob_key, multipart_id=multipart, parts=[], created_at=t, updated_at=t,
            expires_at=t + timedelta(seconds=self.s.upload_expiry_s))))
        return self.get(upload_id, principal)

    def _finished_upload(self, principal: Principal, done: Ingested, length: int,
                         metadata: dict[str, str]) -> Upload:
        row = transaction(self.ctx.engine, lambda c: c.execute(select(_T).where(
            _T.c.session_id == done.session.session_id, _T.c.state == "completed")).first())
        if row is not None:
            return Upload.from_row(row)
        upload_id = secrets.token_hex(16)  # it came as a one-shot upload: record it here
        t = now()
        transaction(self.ctx.engine, lambda c: c.execute(insert(_T).values(
            upload_id=upload_id, key_id=principal.key_id, device_id=done.session.device_id,
            length=length, offset=length, stored=length, meta=metadata,
            session_id=done.session.session_id, sha256=done.session.sha256,
            state="completed", blob_key=done.session.bundle_key, parts=[],
            job_id=done.job.job_id, created_at=t, updated_at=t,
            expires_at=t + timedelta(seconds=self.s.upload_expiry_s))))
        return self.get(upload_id, principal)

    # -- reads
    def get(self, upload_id: str, principal: Principal) -> Upload:
        row = transaction(self.ctx.engine, lambda c: c.execute(
            select(_T).where(_T.c.upload_id == upload_id)).first())
        if row is None or (principal.role == "device"
                           and row.device_id != device_of(principal)):
            raise RequestError(404, "upload.not_found", f"no upload {upload_id[:64]}")
        up = Upload.from_row(row)
        if up.state == "terminated":
            raise RequestError(404, "upload.not_found", f"upload {upload_id} was terminated")
        if up.state in ("expired",) or (up.state == "uploading" and up.expires_at < now()):
            raise RequestError(410, "upload.expired", f"upload {upload_id} expired at "
                               f"{up.expires_at.isoformat()}; start a new one")
        if up.state == "uploading":
            up.offset = up.stored + self._spool_size(up)
        return up

    def _spool_path(self, up: Upload) -> Path:
        return self.spool / f"{up.upload_id}.{len(up.parts) + 1:05d}"

    def _spool_size(self, up: Upload) -> int:
        try:
            return self._spool_path(up).stat().st_size
        except FileNotFoundError:
            return 0

    # -- PATCH
    async def append(self, upload_id: str, principal: Principal, offset: int,
                     body: AsyncIterator[bytes], checksum: tuple[str, bytes] | None,
                     sent_bytes: int | None = None) -> Upload:
        """Append ``body`` at ``offset``; ``sent_bytes``: the request's Content-Length."""
        up = await to_thread.run_sync(self.get, upload_id, principal)
        if up.state != "uploading":  # no lock (its file went with the upload's end)
            return _finished(up, offset, sent_bytes)
        with self._locked(up):
            up = await to_thread.run_sync(self.get, upload_id, principal)
            if up.state != "uploading":
                return _finished(up, offset, sent_bytes)
            if offset != up.offset:
                raise RequestError(409, "upload.offset_mismatch", f"Upload-Offset {offset} "
                                   f"does not match the {up.offset} bytes received; send HEAD "
                                   "and resume from its Upload-Offset",
                                   headers={"Upload-Offset": str(up.offset)})
            whole = self.hashes.at(upload_id, offset)
            chunk_hash = hashlib.new(checksum[0]) if checksum else None
            spool = self._spool_path(up)
            start_size = self._spool_size(up)
            saved = whole.copy() if (whole is not None and checksum) else None
            received = 0
            f = spool.open("ab")
            try:
                async for data in body:
                    if not data:
                        continue
                    if offset + received + len(data) > up.length:
                        raise RequestError(400, "upload.exceeds_length", f"the body runs past "
                                           f"Upload-Length {up.length}")
                    f.write(data)
                    received += len(data)
                    if whole is not None:
                        whole.update(data)
                    if chunk_hash is not None:
                        chunk_hash.update(data)
                    elif f.tell() >= self.part_bytes and offset + received < up.length:
                        f.close()
                        up = await to_thread.run_sync(self._flush, up)
                        spool = self._spool_path(up)
                        f = spool.open("ab")
            except BaseException:
                f.close()
                if checksum:  # a chunk that cannot be verified does not count
                    truncate(spool, start_size)
                    self.hashes.put(upload_id, offset, saved)
                else:
                    self.hashes.put(upload_id, offset + received, whole)
                raise
            f.close()
            if chunk_hash is not None and checksum is not None and \
                    chunk_hash.digest() != checksum[1]:
                truncate(spool, start_size)
                self.hashes.put(upload_id, offset, saved)
                raise RequestError(460, "upload.checksum_mismatch", f"the chunk's "
                                   f"{checksum[0]} does not match Upload-Checksum; it was "
                                   "dropped: send it again",
                                   headers={"Upload-Offset": str(offset)})
            self.hashes.put(upload_id, offset + received, whole)
            up = await to_thread.run_sync(self._after_patch, up, offset + received)
            return up

    def _after_patch(self, up: Upload, offset: int) -> Upload:
        if offset < up.length and self._spool_size(up) >= self.part_bytes:
            up = self._flush(up)
        transaction(self.ctx.engine, lambda c: c.execute(update(_T).where(
            _T.c.upload_id == up.upload_id).values(offset=offset, updated_at=now())))
        up.offset = offset
        if offset == up.length:
            return self._complete(up)
        return up

    def _flush(self, up: Upload) -> Upload:
        """The spool becomes the next part; then the row says so; then a new spool begins
        (a crash between any two steps leaves an offset that is still true)."""
        spool = self._spool_path(up)
        size = spool.stat().st_size if spool.exists() else 0
        if size == 0 and up.parts:
            return up
        assert up.multipart_id is not None
        number = len(up.parts) + 1
        if not spool.exists():
            spool.touch()
        etag = self.ctx.blobs.put_part(up.blob_key, up.multipart_id, number, spool)
        parts = [*up.parts, etag]
        stored = up.stored + size
        transaction(self.ctx.engine, lambda c: c.execute(update(_T).where(
            _T.c.upload_id == up.upload_id).values(parts=parts, stored=stored,
                                                   updated_at=now())))
        spool.unlink(missing_ok=True)
        up.parts, up.stored = parts, stored
        return up

    def _complete(self, up: Upload) -> Upload:
        up = self._flush(up)
        assert up.multipart_id is not None
        try:
            self.ctx.blobs.complete_multipart(up.blob_key, up.multipart_id, list(up.parts))
        except KeyError:  # completed by an earlier try whose answer was lost
            if not self.ctx.blobs.exists(up.blob_key):
                raise RequestError(409, "upload.parts_lost", "the stored parts of this upload "
                                   "are gone; start a new upload") from None
        h = self.hashes.at(up.upload_id, up.length)
        self.hashes.put(up.upload_id, 0, None)
        digest = h.hexdigest() if h is not None else self._rehash(up.blob_key)
        if digest != up.sha256:
            self._reject(up)
            raise RequestError(422, "upload.sha256_mismatch", f"the {up.length} bytes received "
                               f"hash to {digest}, the metadata says {up.sha256}: the bundle "
                               "was damaged on the way; upload it again")
        try:
            with self.ctx.blobs.open_read(up.blob_key) as reader:
                checked_bundle(reader, self.ctx.read_options.limits, up.session_id)
        except RequestError:
            self._reject(up)
            raise
        principal = Principal(up.key_id or "", "device", up.device_id)
        from hdmap.service.ingest import register

        done = register(self.ctx, principal, up.session_id, up.sha256, up.length, up.blob_key)
        transaction(self.ctx.engine, lambda c: c.execute(update(_T).where(
            _T.c.upload_id == up.upload_id).values(state="completed", job_id=done.job.job_id,
                                                   updated_at=now())))
        up.state, up.job_id = "completed", done.job.job_id
        self._drop_lock_file(up)
        return up

    def _rehash(self, key: str) -> str:
        h = hashlib.sha256()
        with self.ctx.blobs.open_read(key) as f:
            while chunk := f.read(1 << 20):
                h.update(chunk)
        return h.hexdigest()

    def _reject(self, up: Upload) -> None:
        self.ctx.blobs.delete(up.blob_key)
        transaction(self.ctx.engine, lambda c: c.execute(update(_T).where(
            _T.c.upload_id == up.upload_id).values(state="rejected", updated_at=now())))
        self._drop_lock_file(up)

    # -- DELETE
    def terminate(self, upload_id: str, principal: Principal) -> None:
        up = self.get(upload_id, principal)
        if up.state == "completed":
            raise RequestError(409, "upload.finished", "a finished upload is a session now; "
                               "it cannot be terminated")
        with self._locked(up):
            up = self.get(upload_id, principal)  # a PATCH may have finished it meanwhile
            if up.state == "completed":
                raise RequestError(409, "upload.finished", "a finished upload is a session "
                                   "now; it cannot be terminated")
            self._discard(up, "terminated")

    def _discard(self, up: Upload, state: str) -> None:
        if up.multipart_id:
            self.ctx.blobs.abort_multipart(up.blob_key, up.multipart_id)
        self._spool_path(up).unlink(missing_ok=True)
        self.hashes.put(up.upload_id, 0, None)
        transaction(self.ctx.engine, lambda c: c.execute(update(_T).where(
            _T.c.upload_id == up.upload_id).values(state=state, updated_at=now())))
        self._drop_lock_file(up)

    def expire(self) -> int:
        """Abort uploads past their ``Upload-Expires`` (abandoned multipart uploads cost
        money until aborted), then sweep this host's spool of what ended uploads left.

        An upload a request is writing right now is left to the next round; one is expired
        only by the conditional update that finds it still ``uploading``, so a PATCH that
        finished it meanwhile wins."""
        rows = transaction(self.ctx.engine, lambda c: c.execute(select(_T).where(
            _T.c.state == "uploading", _T.c.expires_at < now())).all())
        n = 0
        for r in rows:
            up = Upload.from_row(r)
            try:
                with self._locked(up):
                    n += self._expire_one(up)
            except RequestError:  # upload.busy: a PATCH holds it; the next round sees it
                log.info("upload %s expired but busy: left to the next reaper round",
                         up.upload_id)
        self.sweep_spool()
        return n

    def _expire_one(self, up: Upload) -> int:
        claimed = transaction(self.ctx.engine, lambda c: c.execute(update(_T).where(
            _T.c.upload_id == up.upload_id, _T.c.state == "uploading",
            _T.c.expires_at < now()).values(state="expired", updated_at=now())).rowcount)
        if not claimed:
            return 0
        if up.multipart_id:
            self.ctx.blobs.abort_multipart(up.blob_key, up.multipart_id)
        self._spool_path(up).unlink(missing_ok=True)
        self.hashes.put(up.upload_id, 0, None)
        self._drop_lock_file(up)
        return 1

    def sweep_spool(self, min_age_s: float = 600.0) -> int:
        """Delete spool files (parts being filled, lock files) of uploads that ended or that
        no row names, once they are ``min_age_s`` old. Every API host runs this through its
        reaper: a reaper on another machine (a worker's) cannot reach this host's spool, so
        the upload it expired leaves its file here until this sweep."""
        cutoff = time.time() - min_age_s
        files = [f for f in self.spool.iterdir() if f.is_file() and f.stat().st_mtime < cutoff]
        ids = sorted({f.name.split(".", 1)[0] for f in files})
        if not ids:
            return 0
        live = {r[0] for r in transaction(self.ctx.engine, lambda c: c.execute(
            select(_T.c.upload_id).where(_T.c.upload_id.in_(ids),
                                         _T.c.state == "uploading")).all())}
        gone = [f for f in files if f.name.split(".", 1)[0] not in live]
        for f in gone:
            f.unlink(missing_ok=True)
        return len(gone)

    def _drop_lock_file(self, up: Upload) -> None:
        """An upload that ended (completed, rejected, terminated, expired) is never written
        again -- every writer re-reads its state under the lock and stops -- so its lock file
        goes too (else the spool keeps one empty file per upload ever made)."""
        (self.spool / f"{up.upload_id}.lock").unlink(missing_ok=True)

    @contextlib.contextmanager
    def _locked(self, up: Upload) -> Iterator[None]:
        lock = (self.spool / f"{up.upload_id}.lock").open("a")
        try:
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError as exc:
                raise RequestError(409, "upload.busy", "another request is writing this "
                                   "upload; wait for it, then HEAD and resume") from exc
            yield
        finally:
            lock.close()


def _finished(up: Upload, offset: int, sent_bytes: int | None) -> Upload:
    """A PATCH to an upload that is no longer uploading is refused (409), with one exception:
    an empty PATCH at the end offset of a completed upload appends nothing and gets the
    finished upload (204). That is how tus-py-client, a client we do not write, recovers
    after its creation request was answered with a finished upload (the same bytes sent
    again): it PATCHes from 0, is told 409 with the offset, HEADs, and PATCHes nothing at the
    end. A PATCH carrying bytes, at any offset, and any PATCH to a refused, terminated or
    expired upload stay 409."""
    if up.state == "completed" and offset == up.length and sent_bytes == 0:
        return up
    raise RequestError(409, "upload.finished", f"upload {up.upload_id} is {up.state}; "
                       "nothing more can be appended (HEAD shows its job)",
                       headers={"Upload-Offset": str(up.offset)})
