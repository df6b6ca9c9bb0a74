"""Phone uploads: tus 1.0.0 at ``/v1/uploads`` (core, creation, creation-with-upload,
checksum, termination, expiration: the protocol every tus client speaks), and a one-shot
upload of a small zipped bundle at ``/v1/bundles``. A finished upload answers with the job
to poll (``Hdmap-Job-Id`` / ``Hdmap-Job-Url`` headers; ``GET /v1/uploads/{id}`` as JSON)."""

from __future__ import annotations

import asyncio
import base64
from collections.abc import Callable, Coroutine
from email.utils import format_datetime
from typing import Annotated, Any

from fastapi import APIRouter, Header, Query, Request, Response
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute
from starlette.concurrency import run_in_threadpool
from starlette.requests import ClientDisconnect

from hdmap.api.deps import CtxDep, Device
from hdmap.errors import RequestError
from hdmap.service import oneshot
from hdmap.service.context import AppContext
from hdmap.service.ingest import Ingested
from hdmap.service.tus import (
    CHECKSUM_ALGORITHMS,
    TUS_EXTENSIONS,
    TUS_VERSION,
    Upload,
    parse_checksum,
    parse_metadata,
)


class _TusRoute(APIRoute):
    """tus 1.0.0: ``Tus-Resumable`` in every response (but OPTIONS', which has it anyway),
    so the refusals of the tus routes (404, 409, 410, 460, ...) carry it too."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()
        if "/uploads" not in self.path:  # the tus routes (not /bundles)
            return handler

        async def route(request: Request) -> Response:
            try:
                return await handler(request)
            except RequestError as exc:
                exc.headers = {"Tus-Resumable": TUS_VERSION, **exc.headers}
                raise

        return route


router = APIRouter(tags=["uploads"], route_class=_TusRoute)
OCTETS = "application/offset+octet-stream"
#: the tus errors every tus route may answer (problem+json; docs/service.md)
TUS_ERRORS: dict[int | str, dict[str, Any]] = {
    412: {"description": "No or another Tus-Resumable (tus.version)"},
    410: {"description": "The upload expired (upload.expired)"}}


def _tus_headers(ctx: AppContext) -> dict[str, str]:
    return {"Tus-Resumable": TUS_VERSION, "Tus-Version": TUS_VERSION,
            "Tus-Extension": ",".join(TUS_EXTENSIONS),
            "Tus-Max-Size": str(ctx.settings.max_bundle_bytes),
            "Tus-Checksum-Algorithm": ",".join(CHECKSUM_ALGORITHMS)}


def _check_version(tus_resumable: str | None) -> None:
    if tus_resumable != TUS_VERSION:
        raise RequestError(412, "tus.version", f"send 'Tus-Resumable: {TUS_VERSION}' (got "
                           f"{(tus_resumable or 'none')[:20]!r})",
                           headers={"Tus-Version": TUS_VERSION, "Tus-Resumable": TUS_VERSION})


def _upload_headers(up: Upload, request: Request) -> dict[str, str]:
    h = {"Tus-Resumable": TUS_VERSION, "Upload-Offset": str(up.offset),
         "Upload-Length": str(up.length), "Cache-Control": "no-store",
         "Upload-Expires": format_datetime(up.expires_at, usegmt=True)}
    if up.job_id:
        h["Hdmap-Session-Id"] = up.session_id
        h["Hdmap-Job-Id"] = up.job_id
        h["Hdmap-Job-Url"] = str(request.url_for("get_job", job_id=up.job_id))
    return h


def upload_json(up: Upload, request: Request) -> dict[str, Any]:
    return {"upload_id": up.upload_id, "session_id": up.session_id, "state": up.state,
            "offset": up.offset, "length": up.length, "sha256": up.sha256,
            "expires_at": up.expires_at.isoformat().replace("+00:00", "Z"),
            "job_id": up.job_id,
            "job_url": str(request.url_for("get_job", job_id=up.job_id)) if up.job_id else None}


async def _body(request: Request) -> Any:
    """The request body as it streams in; a link that goes silent for
    ``upload_idle_timeout_s`` (a half-open mobile connection) ends it like a disconnect, so
    the bytes that came are kept and the upload is free to resume."""
    idle = request.app.state.ctx.settings.upload_idle_timeout_s
    counter = request.app.state.upload_counter
    stream = request.stream().__aiter__()
    while True:
        try:
            chunk = await asyncio.wait_for(stream.__anext__(), idle)
        except StopAsyncIteration:
            return
        except TimeoutError:
            raise ClientDisconnect() from None
        counter.add(len(chunk))
        yield chunk


@router.options("/uploads", include_in_schema=True, status_code=204,
                summary="tus discovery: version, extensions, size limit (no key needed)")
async def tus_options(ctx: CtxDep) -> Response:
    return Response(status_code=204, headers={**_tus_headers(ctx), "Allow": "OPTIONS, POST"})


@router.post("/uploads", status_code=201, summary="Create a tus upload",
             responses={201: {"description": "Created; Location names the upload",
                              "headers": {"Location": {"schema": {"type": "string"}}}},
                        409: {"description": "The session id was uploaded with other bytes "
                                             "(session.conflict), or the upload is busy"},
                        413: {"description": "Upload-Length over Tus-Max-Size"},
                        415: {"description": "A body without its Content-Type"},
                        460: {"description": "Upload-Checksum mismatch: chunk dropped"},
                        **TUS_ERRORS})
async def create_upload(
        request: Request, ctx: CtxDep, who: Device,
        upload_length: Annotated[int | None, Header(description="bytes of the bundle")] = None,
        upload_metadata: Annotated[str | None, Header(
            description="tus metadata: session_id and sha256 (base64 values), filename")] =
        None,
        tus_resumable: Annotated[str | None, Header()] = None,
        content_type: Annotated[str | None, Header()] = None,
        upload_checksum: Annotated[str | None, Header()] = None) -> Response:
    """tus creation (and creation-with-upload when a body comes with it). Metadata must
    name ``session_id`` (the manifest's) and ``sha256`` (of the whole zip). The same session
    id and sha256 again answers with the finished upload (offset = length): nothing is sent
    twice."""
    _check_version(tus_resumable)
    if content_type != OCTETS and int(request.headers.get("content-length") or 0) > 0:
        raise RequestError(415, "tus.content_type", "a creation request with a body "
                           f"(creation-with-upload) needs Content-Type: {OCTETS}")
    meta = parse_metadata(upload_metadata)
    up = await run_in_threadpool(ctx.uploads.create, who, upload_length, meta)
    if content_type == OCTETS and up.state == "uploading" and up.offset == 0:
        try:
            up = await ctx.uploads.append(up.upload_id, who, 0, _body(request),
                                          parse_checksum(upload_checksum))
        except ClientDisconnect:
            return Response(status_code=400)
    headers = _upload_headers(up, request)
    headers["Location"] = str(request.url_for("head_upload", upload_id=up.upload_id))
    return Response(status_code=201, headers=headers)


@router.head("/uploads/{upload_id}", name="head_upload", summary="tus: the offset to resume",
             responses={**TUS_ERRORS})
async def head_upload(upload_id: str, request: Request, ctx: CtxDep, who: Device,
                      tus_resumable: Annotated[str | None, Header()] = None) -> Response:
    _check_version(tus_resumable)
    up = await run_in_threadpool(ctx.uploads.get, upload_id, who)
    headers = _upload_headers(up, request)
    if up.meta:  # tus 1.0.0: a HEAD MUST answer the metadata the client created it with
        headers["Upload-Metadata"] = _encode_metadata(up.meta)
    return Response(status_code=200, headers=headers)


def _encode_metadata(meta: dict[str, Any]) -> str:
    """``Upload-Metadata`` again from the stored pairs: ``key base64value`` (a key alone
    for an empty value), comma separated."""
    return ",".join(f"{k} {base64.b64encode(str(v).encode()).decode()}" if v else str(k)
                    for k, v in meta.items())


@router.patch("/uploads/{upload_id}", status_code=204, summary="tus: append bytes",
              responses={204: {"description": "Accepted; Upload-Offset is the new offset"},
                         409: {"description": "Upload-Offset does not match, or the upload "
                                              "is busy"},
                         413: {"description": "More bytes than Upload-Length"},
                         415: {"description": "Content-Type is not " + OCTETS},
                         460: {"description": "Upload-Checksum mismatch: chunk dropped"},
                         **TUS_ERRORS})
async def patch_upload(
        upload_id: str, request: Request, ctx: CtxDep, who: Device,
        upload_offset: Annotated[int | None, Header()] = None,
        content_type: Annotated[str | None, Header()] = None,
        upload_checksum: Annotated[str | None, Header()] = None,
        tus_resumable: Annotated[str | None, Header()] = None) -> Response:
    """Append at ``Upload-Offset``. When the last byte arrives the bundle's sha256 is checked,
    the quick checks run, and the session and its job are created: the answer then carries
    ``Hdmap-Job-Id`` and ``Hdmap-Job-Url``."""
    _check_version(tus_resumable)
    if content_type != OCTETS:
        raise RequestError(415, "tus.content_type", f"PATCH needs Content-Type: {OCTETS}")
    if upload_offset is None or upload_offset < 0:
        raise RequestError(400, "tus.offset_required", "send Upload-Offset (from HEAD)")
    try:
        length = request.headers.get("content-length")
        up = await ctx.uploads.append(upload_id, who, upload_offset, _body(request),
                                      parse_checksum(upload_checksum),
                                      int(length) if length and length.isdigit() else None)
    except ClientDisconnect:
        return Response(status_code=400)  # nobody is listening; the bytes that came are kept
    return Response(status_code=204, headers=_upload_headers(up, request))


@router.delete("/uploads/{upload_id}", status_code=204, summary="tus termination",
               responses={**TUS_ERRORS})
async def delete_upload(upload_id: str, ctx: CtxDep, who: Device,
                        tus_resumable: Annotated[str | None, Header()] = None) -> Response:
    _check_version(tus_resumable)
    await run_in_threadpool(ctx.uploads.terminate, upload_id, who)
    return Response(status_code=204, headers={"Tus-Resumable": TUS_VERSION})


@router.get("/uploads/{upload_id}", summary="An upload's state as JSON (and its job)")
async def get_upload(upload_id: str, request: Request, ctx: CtxDep,
                     who: Device) -> dict[str, Any]:
    up = await run_in_threadpool(ctx.uploads.get, upload_id, who)
    return upload_json(up, request)


@router.post("/bundles", status_code=201, summary="One-shot upload of a small zipped bundle",
             responses={409: {"description": "The session id was uploaded with other bytes "
                                             "(session.conflict)"},
                        413: {"description": "Over HDMAP_ONESHOT_MAX_BYTES (upload.too_large)"}},
             openapi_extra={"requestBody": {"required": True, "content": {
                 "application/zip": {"schema": {"type": "string", "format": "binary"}},
                 # the body is read as bytes whatever its type
                 "application/octet-stream": {"schema": {"type": "string",
                                                         "format": "binary"}}}}})
async def oneshot_upload(
        request: Request, ctx: CtxDep, who: Device,
        session_id: Annotated[str, Query(description="the manifest's session_id")],
        sha256: Annotated[str | None, Query(description="SHA-256 of the zip (checked)")] = None,
        content_length: Annotated[int | None, Header(include_in_schema=False)] = None
) -> JSONResponse:
    """The whole zip in one request body (at most ``HDMAP_ONESHOT_MAX_BYTES``, 64 MiB by
    default; use tus above that). Answers with the session and its job."""
    try:
        done = await oneshot.receive(ctx, who, session_id, sha256, content_length,
                                     _body(request))
    except ClientDisconnect:
        return JSONResponse({}, status_code=400)
    return JSONResponse(ingest_json(done, request), status_code=201 if done.created else 200)


def ingest_json(done: Ingested, request: Request) -> dict[str, Any]:
    return {"session_id": done.session.session_id, "created": done.created,
            "job_id": done.job.job_id, "job_state": done.job.state,
            "job_url": str(request.url_for("get_job", job_id=done.job.job_id))}

