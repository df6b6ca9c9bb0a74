"""The one-shot upload: a small zipped bundle in one request body (at most
``HDMAP_ONESHOT_MAX_BYTES``; the tus twin, :mod:`hdmap.service.uploads`, takes larger ones).
The body is hashed as it spools to disk, its sha256 checked, the quick checks run, and the
zip is stored and handed to :func:`hdmap.service.ingest.register` -- the same steps a
finished tus upload takes."""

from __future__ import annotations

import hashlib
import tempfile
from collections.abc import AsyncIterator
from pathlib import Path

from anyio import to_thread

from hdmap.errors import RequestError
from hdmap.service.ingest import (
    IngestContext,
    Ingested,
    bundle_key,
    check_ids,
    checked_bundle,
    existing_session,
    register,
)
from hdmap.service.keys import Principal


async def receive(ctx: IngestContext, who: Principal, session_id: str, sha256: str | None,
                  content_length: int | None, body: AsyncIterator[bytes]) -> Ingested:
    """Spool ``body`` (refused past the one-shot limit), check its sha256 when given, and
    make it a session and its job (or find them, for the same bytes again). Whatever the
    body's iterator raises (a client that went away) reaches the caller, the spool gone."""
    limit = ctx.settings.oneshot_max_bytes
    if content_length is not None and content_length > limit:
        raise RequestError(413, "upload.too_large", f"{content_length} bytes is over the "
                           f"one-shot limit of {limit}; use the tus endpoint /v1/uploads")
    check_ids(session_id, sha256 or "0" * 64)
    spool = ctx.settings.spool_dir()
    spool.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile(dir=spool, prefix="oneshot-", suffix=".zip") as f:
        h = hashlib.sha256()
        n = 0
        async for chunk in body:
            n += len(chunk)
            if n > limit:
                raise RequestError(413, "upload.too_large", f"the body is over the "
                                   f"one-shot limit of {limit} bytes; use /v1/uploads")
            h.update(chunk)
            f.write(chunk)
        f.flush()
        digest = h.hexdigest()
        if sha256 and digest != sha256.lower():
            raise RequestError(422, "upload.sha256_mismatch", f"the body hashes to {digest}, "
                               f"not {sha256}: it was damaged on the way; send it again")
        return await to_thread.run_sync(_store, ctx, who, session_id, digest, n, Path(f.name))


def _store(ctx: IngestContext, who: Principal, session_id: str, digest: str, size: int,
           path: Path) -> Ingested:
    done = existing_session(ctx, who, session_id, digest)
    if done is not None:
        return done
    with path.open("rb") as reader:
        checked_bundle(reader, ctx.read_options.limits, session_id)
    key = bundle_key(session_id, f"oneshot-{digest[:16]}")
    ctx.blobs.put_file(key, path)
    return register(ctx, who, session_id, digest, size, key)
