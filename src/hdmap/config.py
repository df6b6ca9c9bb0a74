"""The one settings class. Build it with :func:`load_settings`; nothing is read at import.

With no ``HDMAP_*`` variables at all, everything runs embedded under ``data_dir``: the SQLite
map (``map.sqlite``), the service tables (``service.sqlite``), bundles in ``blobs/``, a
Celery broker on SQLite (``broker.sqlite``, kombu's SQLAlchemy transport) and upload spools
in ``spool/``. Each URL that is set replaces its embedded part (PostGIS, Redis, S3).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


def _is_postgres(url: str) -> bool:
    return url.startswith(("postgresql://", "postgresql+psycopg://", "postgres://"))


class Settings(BaseSettings):
    """Service configuration, from ``HDMAP_*`` environment variables (or a ``.env`` file)."""

    model_config = SettingsConfigDict(env_prefix="HDMAP_", env_file=".env", extra="ignore")

    # -- where things live
    data_dir: Path = Path("hdmap-data")
    map_url: str | None = None  # postgresql://... or a SQLite file; None: data_dir/map.sqlite
    database_url: str | None = None  # jobs, uploads, keys; None: map_url if PostgreSQL, else
    #                                   data_dir/service.sqlite
    redis_url: str | None = None  # Celery broker; None: SQLite broker under data_dir
    s3_endpoint_url: str | None = None  # MinIO or any S3-compatible store
    s3_bucket: str = "hdmap-bundles"
    s3_region: str = "us-east-1"
    s3_access_key: str | None = None  # None: boto3's usual chain (AWS_* variables, ...)
    s3_secret_key: str | None = None
    s3_multipart_mb: int = Field(8, ge=5)
    s3_timeout_s: float = Field(30.0, gt=0)  # connect and read timeout of one S3 request
    s3_retries: int = Field(5, ge=1)  # botocore attempts per S3 call (standard mode)
    blob_backend: Literal["auto", "local", "s3"] = "auto"  # auto: s3 when an endpoint is set
    blob_dir: str | None = None  # local bundle directory; None: data_dir/blobs
    models_dir: str | None = None  # None: the reference models shipped with hdmap
    perception: str = "onnx"  # or "module:factory" (a plug-in; the demo's oracle is one)
    # -- reading bundles
    gnss_provider_preference: tuple[str, ...] = ("GPS", "FLP", "NLP")
    max_gnss_gap_s: float = Field(2.0, gt=0)
    max_bundle_bytes: int = Field(8 * 1024**3, gt=0)
    max_zip_ratio: float = Field(200.0, gt=1)  # an entry's or a whole zip's inflated/stored
    max_inflated_bytes: int = Field(16 * 1024**3, gt=0)  # what one bundle's zip may inflate to
    # -- the pipeline
    keyframe_every_s: float = Field(0.1, ge=0)
    keyframe_every_m: float = Field(1.0, ge=0)
    min_confidence: float = Field(0.3, ge=0, le=1)
    max_range_m: float = Field(40.0, gt=0)
    max_h_acc_m: float = Field(8.0, gt=0)
    align: bool = True
    level_attitude: bool = True  # remove the attitude's tilt error (accelerometer + GNSS)
    delete_rule: Literal["visible", "region", "evidence"] = "evidence"  # docs/algorithm.md
    # "incremental": a session's apply steps the stored state (docs/persistence.md)
    apply_mode: Literal["replay", "incremental"] = "replay"
    # incremental: the refit task (hdmap.refit, queue mapping) is sent after every N fast
    # applies (0: never) ...
    refit_every: int = Field(0, ge=0)
    refit_tolerance: float = Field(0.01, ge=0)  # ... and replays only if a parameter moved more
    refit_interval_s: float = Field(0.0, ge=0)  # ... and by Celery beat every S s (0: never)
    perception_threads: int = Field(2, ge=1)
    # onnxruntime execution providers in order, comma-separated; those the installed build
    # lacks are skipped and the CPU is always last (a GPU worker with onnxruntime-gpu: CUDA)
    onnx_providers: str = "CUDAExecutionProvider,CPUExecutionProvider"
    # the real-image detector (models/hdmap-det-coco) runs on every n-th keyframe, ours on
    # all (1: both on every keyframe; docs/perception.md has what each stride costs)
    real_detector_every: int = Field(3, ge=1)
    # -- evidence images (hdmap.pipeline.evidence, docs/api.md "Evidence")
    evidence: bool = True  # keep crops, keyframes and views while perceiving
    evidence_days: float = Field(90.0, gt=0)  # the reaper removes evidence older than this
    evidence_crop_px: int = Field(256, ge=32, le=1024)  # a crop's long side
    evidence_keyframe_px: int = Field(256, ge=64, le=2048)  # a keyframe's / view's long side
    evidence_view_every: int = Field(5, ge=1)  # every n-th keyframe kept as a view
    evidence_jpeg_quality: int = Field(60, ge=10, le=100)
    # all of a session's evidence images at most this share of its bundle's bytes (0: no cap;
    # hdmap.pipeline.evidence_budget)
    evidence_max_share: float = Field(0.05, ge=0.0, le=1.0)
    # -- uploads
    oneshot_max_bytes: int = Field(64 * 1024**2, gt=0)
    upload_expiry_s: int = Field(24 * 3600, gt=0)
    upload_idle_timeout_s: float = Field(60.0, gt=0)  # a PATCH silent this long is cut
    # -- jobs and workers
    job_max_attempts: int = Field(3, ge=1)
    job_heartbeat_s: float = Field(5.0, gt=0)
    job_stale_s: float = Field(60.0, gt=0)  # a running job silent this long is reaped
    job_publish_grace_s: float = Field(120.0, gt=0)  # a queued job untouched this long: resent
    reaper_interval_s: float = Field(15.0, gt=0)
    task_soft_time_limit_s: int = Field(1800, gt=0)
    task_time_limit_s: int = Field(2100, gt=0)
    visibility_timeout_s: int = Field(2400, gt=0)
    task_infra_retries: int = Field(8, ge=0)  # an outage: Celery retries, then job fails
    task_retry_max_delay_s: float = Field(60.0, gt=0)  # backoff 1, 2, 4, ... up to this
    worker_max_memory_per_child_kb: int = Field(3_000_000, gt=0)
    worker_max_tasks_per_child: int = Field(50, gt=0)
    embedded_workers: int = Field(1, ge=0)  # worker processes `hdmap serve` starts itself
    # -- the API
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    rate_limit_per_minute: int = Field(600, ge=1)  # requests per key
    viewer_tile_url: str | None = None  # a basemap for /viewer, e.g. https://.../{z}/{x}/{y}.png
    viewer_tile_attribution: str | None = None
    log_level: str = "info"

    @model_validator(mode="after")
    def _limits_in_order(self) -> Settings:
        if not self.task_soft_time_limit_s < self.task_time_limit_s < self.visibility_timeout_s:
            raise ValueError("need task_soft_time_limit_s < task_time_limit_s < "
                             "visibility_timeout_s (a task must die before Redis redelivers it)")
        return self

    # -- what the settings resolve to
    def map_store_url(self) -> str:
        return self.map_url or str(self.data_dir / "map.sqlite")

    def service_db_url(self) -> str:
        """SQLAlchemy URL of the service tables (jobs, uploads, keys)."""
        if self.database_url:
            url = self.database_url
        elif self.map_url and _is_postgres(self.map_url):
            url = self.map_url
        else:
            return "sqlite:///" + str((self.data_dir / "service.sqlite").resolve())
        if url.startswith("postgresql://"):
            return "postgresql+psycopg://" + url[len("postgresql://"):]
        if not _is_postgres(url) and not url.startswith("sqlite:"):
            return "sqlite:///" + str(Path(url).resolve())
        return url

    def broker_url(self) -> str:
        if self.redis_url:
            return self.redis_url
        return "sqla+sqlite:///" + str((self.data_dir / "broker.sqlite").resolve())

    def blob_kind(self) -> Literal["local", "s3"]:
        if self.blob_backend != "auto":
            return self.blob_backend
        return "s3" if self.s3_endpoint_url and not self.blob_dir else "local"

    def blob_path(self) -> Path:
        return Path(self.blob_dir) if self.blob_dir else self.data_dir / "blobs"

    def spool_dir(self) -> Path:
        return self.data_dir / "spool"

    def embedded(self) -> bool:
        """True when nothing external is configured (the demo and laptops)."""
        return not (self.redis_url or (self.map_url and _is_postgres(self.map_url))
                    or self.database_url)


def load_settings(**overrides: object) -> Settings:
    """Build the settings from the environment, with explicit ``overrides`` winning."""
    return Settings(**overrides)  # type: ignore[arg-type]
