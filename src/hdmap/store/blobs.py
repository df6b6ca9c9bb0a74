"""Object storage for bundles: S3 through boto3 (``endpoint_url`` for MinIO or any
S3-compatible store) and a local directory. Both stream: uploads and downloads go through
files in chunks (multipart above ``multipart_mb``), never a whole bundle in memory.
Timeouts and connection failures are :class:`hdmap.errors.InfraError` (ours: retried)."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path
from typing import Protocol

from hdmap.errors import InfraError

CHUNK = 1024 * 1024


class BlobStore(Protocol):
    def put_file(self, key: str, path: Path) -> str: ...

    def get_file(self, key: str, path: Path) -> None: ...

    def exists(self, key: str) -> bool: ...

    def delete(self, key: str) -> None: ...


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

    def exists(self, key: str) -> bool:
        return self._path(key).exists()

    def delete(self, key: str) -> None:
        self._path(key).unlink(missing_ok=True)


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

        try:
            self.client.head_bucket(Bucket=self.bucket)
        except ClientError:
            self._call(self.client.create_bucket, Bucket=self.bucket)

    def _call(self, fn: object, *args: object, **kw: object) -> object:
        from botocore.exceptions import BotoCoreError, ClientError, EndpointConnectionError

        try:
            return fn(*args, **kw)  # type: ignore[operator]
        except (EndpointConnectionError, BotoCoreError) as exc:
            raise InfraError(f"object storage unavailable: {exc}") from exc
        except ClientError as exc:
            code = exc.response.get("Error", {}).get("Code", "")
            if code in ("404", "NoSuchKey", "NotFound"):
                raise KeyError(kw.get("Key", "")) from exc
            if code.startswith("5") or code in ("SlowDown", "RequestTimeout"):
                raise InfraError(f"object storage error {code}") from exc
            raise

    def put_file(self, key: str, path: Path) -> str:
        digest = sha256_file(path)
        self._call(self.client.upload_file, str(path), self.bucket, _safe_key(key),
                   ExtraArgs={"Metadata": {"sha256": digest}}, Config=self.transfer)
        return digest

    def get_file(self, key: str, path: Path) -> None:
        self._call(self.client.download_file, self.bucket, _safe_key(key), str(path),
                   Config=self.transfer)

    def exists(self, key: str) -> bool:
        try:
            self._call(self.client.head_object, Bucket=self.bucket, Key=_safe_key(key))
        except KeyError:
            return False
        return True

    def delete(self, key: str) -> None:
        self._call(self.client.delete_object, Bucket=self.bucket, Key=_safe_key(key))
