"""The one settings class. Build it with :func:`load_settings`; nothing is read at import."""

from __future__ import annotations

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Service configuration, from ``HDMAP_*`` environment variables (or a ``.env`` file)."""

    model_config = SettingsConfigDict(env_prefix="HDMAP_", env_file=".env", extra="ignore")

    database_url: str = "postgresql+psycopg://postgres@127.0.0.1:5432/hdmap"
    redis_url: str = "redis://127.0.0.1:6379/0"
    map_url: str = "postgresql://postgres@127.0.0.1:5432/hdmap"  # or a SQLite file path
    s3_endpoint_url: str | None = None  # MinIO or any S3-compatible store; None = AWS
    s3_bucket: str = "hdmap-bundles"
    s3_region: str = "us-east-1"
    s3_access_key: str | None = None  # None: boto3's usual chain (AWS_* variables, ...)
    s3_secret_key: str | None = None
    s3_multipart_mb: int = Field(8, ge=5)
    blob_dir: str | None = None  # a local directory instead of S3 (laptops, the demo)
    gnss_provider_preference: tuple[str, ...] = ("GPS", "FLP", "NLP")
    max_gnss_gap_s: float = Field(2.0, gt=0)
    max_bundle_bytes: int = Field(8 * 1024**3, gt=0)
    max_zip_ratio: float = Field(200.0, gt=1)


def load_settings(**overrides: object) -> Settings:
    """Build the settings from the environment, with explicit ``overrides`` winning."""
    return Settings(**overrides)  # type: ignore[arg-type]
