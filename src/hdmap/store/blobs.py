"""Object storage for bundles: S3 through boto3 (``endpoint_url`` for MinIO or any
S3-compatible store) and a local directory. Both stream: uploads and downloads go through
files in chunks (multipart above ``multipart_mb``), never a whole bundle in memory.
Timeouts and connection failures are :class:`hdmap.errors.InfraError` (ours: retried)."""

from __future__ import annotations

import hashlib
import io
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO, Protocol

from hdmap.errors import InfraError

CHUNK = 1024 * 1024


class BlobStore(Protocol):
    def put_file(self, key: str, path: Path) -> str: ...

    def get_file(self, key: str, path: Path) -> None: ...

    def put_bytes(self, key: str, data: bytes) -> None: ...

    def get_bytes(self, key: str) -> bytes: ...

    def open_read(self, key: str) -> BinaryIO:
        """A seekable reader (S3: ranged GETs), for looking into a zip without fetching it."""
        ...

    def size(self, key: str) -> int: ...

    def exists(self, key: str) -> bool: ...

    def delete(self, key: str) -> None: ...

    def delete_many(self, keys: list[str]) -> int:
        """Delete ``keys`` (missing ones are no error) in as few requests as the store
        allows (S3: DeleteObjects, up to 1000 a request); the number of keys asked for."""
        ...

    def list_keys(self, prefix: str) -> Iterator[tuple[str, float]]:
        """Every object whose key starts with ``prefix``: (key, last modified, Unix s)."""
        ...

    # multipart writes (tus uploads): parts numbered from 1, written in any order, each
    # idempotent; all but the last at least 5 MiB on S3
    def start_multipart(self, key: str) -> str: ...

    def put_part(self, key: str, upload_id: str, number: int, path: Path) -> str: ...

    def complete_multipart(self, key: str, upload_id: str, etags: list[str]) -> None: ...

    def abort_multipart(self, key: str, upload_id: str) -> None: ...


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        while chunk := f.read(CHUNK):
            h.update(chunk)
    return h.hexdigest()


def _safe_key(key: str) -> str:
    parts = key.split("/")
    if not key or key.startswith("/") or any(p in ("", ".", "..") for p in parts):
        raise ValueError(f"invalid object key {key!r}")
    return key


class LocalBlobStore:
    """Objects as files under ``root`` (keys are relative paths)."""

    def __init__(self, root: Path) -> None:
        self.root = root
        root.mkdir(parents=True, exist_ok=True)

    def _path(self, key: str) -> Path:
        return self.root / _safe_key(key)

    def put_file(self, key: str, path: Path) -> str:
        dest = self._path(key)
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = dest.with_name(dest.name + ".part")
        with path.open("rb") as src, tmp.open("wb") as dst:
            shutil.copyfileobj(src, dst, CHUNK)
        tmp.replace(dest)  # atomic: a reader never sees half an object
        return sha256_file(dest)

    def get_file(self, key: str, path: Path) -> None:
        src = self._path(key)
        if not src.exists():
            raise KeyError(key)
        with src.open("rb") as s, path.open("wb") as d:
            shutil.copyfileobj(s, d, CHUNK)

    def put_bytes(self, key: str, data: bytes) -> None:
        dest = self._path(key)
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = dest.with_name(dest.name + ".part")
        tmp.write_bytes(data)
        tmp.replace(dest)

    def get_bytes(self, key: str) -> bytes:
        try:
            return self._path(key).read_bytes()
        except FileNotFoundError:
            raise KeyError(key) from None

    def open_read(self, key: str) -> BinaryIO:
        try:
            return self._path(key).open("rb")
        except FileNotFoundError:
            raise KeyError(key) from None

    def size(self, key: str) -> int:
        try:
            return self._path(key).stat().st_size
        except FileNotFoundError:
            raise KeyError(key) from None

    def exists(self, key: str) -> bool:
        return self._path(key).exists()

    def delete(self, key: str) -> None:
        path = self._path(key)
        path.unlink(missing_ok=True)
        self._prune(path.parent)

    def delete_many(self, keys: list[str]) -> int:
        folders: set[Path] = set()
        for key in keys:
            path = self._path(key)
            path.unlink(missing_ok=True)
            folders.add(path.parent)
        for folder in sorted(folders, key=lambda f: len(f.parts), reverse=True):
            self._prune(folder)
        return len(keys)

    def list_keys(self, prefix: str) -> Iterator[tuple[str, float]]:
        """In key order (a folder's names sorted, each folder's keys together), one folder
        at a time: never every key under ``prefix`` in memory at once."""
        base = self.root / prefix.rsplit("/", 1)[0] if "/" in prefix else self.root
        if base.is_dir():
            yield from self._walk(base, prefix)

    def _walk(self, folder: Path, prefix: str) -> Iterator[tuple[str, float]]:
        try:
            entries = sorted(os.scandir(folder), key=lambda e: e.name)
        except FileNotFoundError:  # removed meanwhile
            return
        for entry in entries:
            key = Path(entry.path).relative_to(self.root).as_posix()
            if entry.is_dir(follow_symlinks=False):
                if key.startswith(prefix) or prefix.startswith(key + "/"):
                    yield from self._walk(Path(entry.path), prefix)
            elif key.startswith(prefix) and not key.endswith(".part"):
                try:
                    yield key, entry.stat().st_mtime
                except FileNotFoundError:  # removed meanwhile
                    continue

    def _prune(self, folder: Path) -> None:
        """Remove ``folder`` and the folders above it while they are empty, up to the root
        (a refused or terminated upload leaves no empty ``bundles/<session>/``)."""
        while folder != self.root and folder.is_relative_to(self.root):
            try:
                folder.rmdir()
            except FileNotFoundError:  # already gone (another request pruned it): go on up
                folder = folder.parent
                continue
            except OSError:  # not empty (or in use): it and those above stay
                return
            folder = folder.parent

    def _parts_dir(self, key: str, upload_id: str) -> Path:
        return self._path(key).with_name(self._path(key).name + f".mp-{_safe_key(upload_id)}")

    def start_multipart(self, key: str) -> str:
        upload_id = os.urandom(8).hex()
        self._parts_dir(key, upload_id).mkdir(parents=True, exist_ok=True)
        return upload_id

    def put_part(self, key: str, upload_id: str, number: int, path: Path) -> str:
        d = self._parts_dir(key, upload_id)
        if not d.is_dir():
            raise KeyError(f"{key} (multipart {upload_id})")
        tmp = d / f"{number:05d}.tmp"
        shutil.copyfile(path, tmp)
        tmp.replace(d / f"{number:05d}")  # idempotent: a part written twice is one part
        return sha256_file(d / f"{number:05d}")[:32]

    def complete_multipart(self, key: str, upload_id: str, etags: list[str]) -> None:
        d = self._parts_dir(key, upload_id)
        dest = self._path(key)
        if not d.is_dir():
            if dest.exists():
                return  # completed before
            raise KeyError(f"{key} (multipart {upload_id})")
        tmp = dest.with_name(dest.name + ".part")
        with tmp.open("wb") as out:
            for n in range(1, len(etags) + 1):
                with (d / f"{n:05d}").open("rb") as part:
                    shutil.copyfileobj(part, out, CHUNK)
        tmp.replace(dest)
        shutil.rmtree(d, ignore_errors=True)
        self._prune(d.parent)

    def abort_multipart(self, key: str, upload_id: str) -> None:
        d = self._parts_dir(key, upload_id)
        shutil.rmtree(d, ignore_errors=True)
        self._prune(d.parent)


class S3BlobStore:
    """Objects in an S3 bucket. ``multipart_mb``: parts of this size above this size."""

    def __init__(self, bucket: str, endpoint_url: str | None = None, region: str = "us-east-1",
                 access_key: str | None = None, secret_key: str | None = None,
                 multipart_mb: int = 8, timeout_s: float = 30.0, retries: int = 5) -> None:
        import boto3
        from boto3.s3.transfer import TransferConfig
        from botocore.config import Config

        self.bucket = bucket
        self.client = boto3.client(
            "s3", endpoint_url=endpoint_url, region_name=region, aws_access_key_id=access_key,
            aws_secret_access_key=secret_key,
            config=Config(connect_timeout=timeout_s, read_timeout=timeout_s,
                          retries={"max_attempts": retries, "mode": "standard"},
                          s3={"addressing_style": "path"}))
        mb = 1024 * 1024
        # Memory in flight is bounded: at most max_concurrency parts on upload, and on
        # download max_io_queue x io_chunksize (256 KiB) waiting for the disk (s3transfer's
        # default queue of 100 held 25 MB when the machine was busy).
        self.transfer = TransferConfig(multipart_threshold=multipart_mb * mb,
                                       multipart_chunksize=multipart_mb * mb,
                                       max_concurrency=2, max_io_queue=16, use_threads=True)

    def ensure_bucket(self) -> None:
        from botocore.exceptions import ClientError

        try:  # an outage (timeout, 5xx) is InfraError from _call, not "no bucket"
            self._call(self.client.head_bucket, Bucket=self.bucket)
        except (KeyError, ClientError):
            self._call(self.client.create_bucket, Bucket=self.bucket)

    def _call(self, fn: object, *args: object, **kw: object) -> object:
        from boto3.exceptions import S3UploadFailedError
        from botocore.exceptions import BotoCoreError, ClientError, EndpointConnectionError
        from s3transfer.exceptions import RetriesExceededError

        try:
            return fn(*args, **kw)  # type: ignore[operator]
        except (EndpointConnectionError, BotoCoreError, RetriesExceededError,
                S3UploadFailedError) as exc:  # the transfer manager's own, after its retries
            raise InfraError(f"object storage unavailable: {exc}", "infra.storage") from exc
        except ClientError as exc:
            code = exc.response.get("Error", {}).get("Code", "")
            status = int(exc.response.get("ResponseMetadata", {}).get("HTTPStatusCode", 0))
            if code in ("404", "NoSuchKey", "NotFound"):
                raise KeyError(kw.get("Key", "")) from exc
            # S3 names its 5xx InternalError, ServiceUnavailable, ...: the status tells
            if status >= 500 or code.startswith("5") or code in ("SlowDown", "RequestTimeout"):
                raise InfraError(f"object storage error {code or status}",
                                 "infra.storage") from exc
            raise

    def put_file(self, key: str, path: Path) -> str:
        digest = sha256_file(path)
        self._call(self.client.upload_file, str(path), self.bucket, _safe_key(key),
                   ExtraArgs={"Metadata": {"sha256": digest}}, Config=self.transfer)
        return digest

    def get_file(self, key: str, path: Path) -> None:
        self._call(self.client.download_file, self.bucket, _safe_key(key), str(path),
                   Config=self.transfer)

    def put_bytes(self, key: str, data: bytes) -> None:
        self._call(self.client.put_object, Bucket=self.bucket, Key=_safe_key(key), Body=data)

    def get_bytes(self, key: str) -> bytes:
        r: Any = self._call(self.client.get_object, Bucket=self.bucket, Key=_safe_key(key))
        return bytes(r["Body"].read())

    def open_read(self, key: str) -> BinaryIO:
        return _S3RangeReader(self, _safe_key(key), self.size(key))  # type: ignore[return-value]

    def size(self, key: str) -> int:
        r: Any = self._call(self.client.head_object, Bucket=self.bucket, Key=_safe_key(key))
        return int(r["ContentLength"])

    def read_range(self, key: str, start: int, end: int) -> bytes:
        """Bytes ``start`` to ``end`` (exclusive)."""
        if end <= start:
            return b""
        r: Any = self._call(self.client.get_object, Bucket=self.bucket, Key=key,
                            Range=f"bytes={start}-{end - 1}")
        return bytes(r["Body"].read())

    def exists(self, key: str) -> bool:
        try:
            self._call(self.client.head_object, Bucket=self.bucket, Key=_safe_key(key))
        except KeyError:
            return False
        return True

    def delete(self, key: str) -> None:
        self._call(self.client.delete_object, Bucket=self.bucket, Key=_safe_key(key))

    def delete_many(self, keys: list[str]) -> int:
        for start in range(0, len(keys), 1000):
            batch = [{"Key": _safe_key(k)} for k in keys[start:start + 1000]]
            r: Any = self._call(self.client.delete_objects, Bucket=self.bucket,
                                Delete={"Objects": batch, "Quiet": True})
            failed = r.get("Errors", [])
            if failed:
                first = failed[0]
                raise InfraError(f"object storage did not delete {len(failed)} of "
                                 f"{len(batch)} objects (first {first.get('Key')!r}: "
                                 f"{first.get('Code')})", "infra.storage")
        return len(keys)

    def list_keys(self, prefix: str) -> Iterator[tuple[str, float]]:
        token: str | None = None
        while True:
            kw: dict[str, Any] = {"Bucket": self.bucket, "Prefix": prefix}
            if token:
                kw["ContinuationToken"] = token
            r: Any = self._call(self.client.list_objects_v2, **kw)
            for item in r.get("Contents", []):
                yield str(item["Key"]), float(item["LastModified"].timestamp())
            if not r.get("IsTruncated"):
                return
            token = str(r["NextContinuationToken"])

    def start_multipart(self, key: str) -> str:
        r: Any = self._call(self.client.create_multipart_upload, Bucket=self.bucket,
                            Key=_safe_key(key))
        return str(r["UploadId"])

    def put_part(self, key: str, upload_id: str, number: int, path: Path) -> str:
        with path.open("rb") as f:  # one part: at most s3_multipart_mb plus one request
            r: Any = self._call(self.client.upload_part, Bucket=self.bucket,
                                Key=_safe_key(key), UploadId=upload_id, PartNumber=number,
                                Body=f)
        return str(r["ETag"])

    def complete_multipart(self, key: str, upload_id: str, etags: list[str]) -> None:
        self._call(self.client.complete_multipart_upload, Bucket=self.bucket,
                   Key=_safe_key(key), UploadId=upload_id,
                   MultipartUpload={"Parts": [{"ETag": e, "PartNumber": i + 1}
                                              for i, e in enumerate(etags)]})

    def abort_multipart(self, key: str, upload_id: str) -> None:
        try:
            self._call(self.client.abort_multipart_upload, Bucket=self.bucket,
                       Key=_safe_key(key), UploadId=upload_id)
        except KeyError:
            return  # already gone: nothing left to pay for


class _S3RangeReader(io.RawIOBase):
    """A seekable, read-only file over one S3 object, reading by ranged GETs (zipfile reads
    the central directory at the end and one member: a few requests, not the whole object)."""

    def __init__(self, store: S3BlobStore, key: str, size: int) -> None:
        self.store, self.key, self.length, self.pos = store, key, size, 0

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def tell(self) -> int:
        return self.pos

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        base = {io.SEEK_SET: 0, io.SEEK_CUR: self.pos, io.SEEK_END: self.length}[whence]
        self.pos = max(0, base + offset)
        return self.pos

    def readinto(self, b: Any) -> int:
        n = min(len(b), self.length - self.pos)
        if n <= 0:
            return 0
        data = self.store.read_range(self.key, self.pos, self.pos + n)
        b[:len(data)] = data
        self.pos += len(data)
        return len(data)
