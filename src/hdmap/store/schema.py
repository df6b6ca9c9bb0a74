"""The schema, written once (SQLAlchemy 2 + GeoAlchemy2): the Alembic migrations in
``hdmap/migrations/`` create exactly this on PostGIS, and the SQLite store generates its DDL
from it (:mod:`hdmap.store.sqlite_schema`); tests compare all three, column by column.

Positions are PointZ in EPSG:4326 (lon, lat, ellipsoidal height m) with GiST indexes; on
SQLite each is three REAL columns, named by the column's ``info["sqlite"]`` (default: ``lat``,
``lon``, ``h`` after the name's prefix before ``geom``), and its index one on the first two.
Times: a column's suffix says its unit. The map's times (``*_ns``: recordings, revisions,
proposals, decisions) are Unix ns, ``BIGINT``, on both backends; the service's wall-clock
bookkeeping (``*_at``: sessions, jobs, uploads, keys) is ``DateTime(timezone=True)`` on both
(SQLAlchemy maps it)."""

from __future__ import annotations

from typing import Any

from geoalchemy2 import Geometry
from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    false,
    text,
)
from sqlalchemy.dialects.postgresql import JSONB
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column


def point(nullable: bool = False) -> Geometry:
    """A PointZ (EPSG:4326) type; one instance per column (GeoAlchemy2 keeps nullability on
    the type)."""
    return Geometry("POINTZ", srid=4326, spatial_index=False, nullable=nullable)


def on_sqlite(lat: str, lon: str, h: str) -> dict[str, Any]:
    """A PointZ column's ``info``: the names of its three columns on SQLite."""
    return {"sqlite": (lat, lon, h)}


NAMING = {"ix": "ix_%(table_name)s_%(column_0_name)s", "uq": "uq_%(table_name)s_%(column_0_name)s",
          "fk": "fk_%(table_name)s_%(column_0_name)s", "pk": "pk_%(table_name)s"}
PORTABLE_JSON = JSON().with_variant(JSONB(), "postgresql")  # service tables run on SQLite too


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)


class MapObjectRow(Base):
    """The current HD map: surveyed objects (``source`` 'survey', kept as imported in
    ``survey_geom``) and phone-made ones, with the engine's bookkeeping."""

    __tablename__ = "map_objects"
    object_id: Mapped[str] = mapped_column(String(128), primary_key=True)
    cls: Mapped[str] = mapped_column(String(64), nullable=False)
    geom: Mapped[Any] = mapped_column(point(), nullable=False)
    source: Mapped[str] = mapped_column(String(16), nullable=False, default="survey")
    survey_geom: Mapped[Any] = mapped_column(point(True), nullable=True)  # surveyed: as imported
    attributes: Mapped[dict[str, Any]] = mapped_column(JSONB, nullable=False, default=dict)
    status: Mapped[str] = mapped_column(String(16), nullable=False, default="active")
    first_seen_ns: Mapped[int | None] = mapped_column(BigInteger)
    last_seen_ns: Mapped[int | None] = mapped_column(BigInteger)
    support: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    misses: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    revision: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    # which sessions saw or missed it: rows of object_sessions (ObjectSessionRow)
    # delete_rule "evidence": the existence belief (log-odds), kept for the incremental apply
    existence_llr: Mapped[float] = mapped_column(Float, nullable=False, default=0.0,
                                                 server_default="0")
    __table_args__ = (Index("ix_map_objects_geom", "geom", postgresql_using="gist"),
                      Index("ix_map_objects_survey_geom", "survey_geom", postgresql_using="gist"),
                      Index("ix_map_objects_cls", "cls"))


class SessionRow(Base):
    """An uploaded session: who sent it, where its bundle is stored, its checksum, and (after
    perception) its time span and trajectory. One row per session id."""

    __tablename__ = "sessions"
    session_id: Mapped[str] = mapped_column(String(64), primary_key=True)
    device_id: Mapped[str] = mapped_column(String(128), nullable=False, default="")
    key_id: Mapped[str | None] = mapped_column(String(32))
    bundle_key: Mapped[str] = mapped_column(Text, nullable=False)
    sha256: Mapped[str] = mapped_column(String(64), nullable=False)
    bytes: Mapped[int] = mapped_column(BigInteger, nullable=False)
    job_id: Mapped[str | None] = mapped_column(String(64))
    t_start_ns: Mapped[int | None] = mapped_column(BigInteger)
    t_end_ns: Mapped[int | None] = mapped_column(BigInteger)
    trajectory: Mapped[list[Any] | None] = mapped_column(PORTABLE_JSON)  # [lon, lat, h, t_ns]
    created_at: Mapped[Any] = mapped_column(DateTime(timezone=True), nullable=False)
    __table_args__ = (Index("ix_sessions_device_id", "device_id"),)


class JobRow(Base):
    """A processing job, the source of truth (Celery carries only its id): queued ->
    validating -> perceiving -> mapping -> succeeded, or failed (with a code) or cancelled.
    ``claimed_by`` / ``heartbeat_at``: the task working on it and when it last said so."""

    __tablename__ = "jobs"
    job_id: Mapped[str] = mapped_column(String(64), primary_key=True)
    session_id: Mapped[str] = mapped_column(String(64), nullable=False, unique=True)
    device_id: Mapped[str] = mapped_column(String(128), nullable=False, default="")
    state: Mapped[str] = mapped_column(String(16), nullable=False)
    stage: Mapped[str | None] = mapped_column(String(16))
    progress: Mapped[float] = mapped_column(Float, nullable=False, default=0.0)
    attempts: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    error_code: Mapped[str | None] = mapped_column(String(64))
    error_message: Mapped[str | None] = mapped_column(Text)
    problems: Mapped[list[Any] | None] = mapped_column(PORTABLE_JSON)
    timings: Mapped[dict[str, Any]] = mapped_column(PORTABLE_JSON, nullable=False, default=dict)
    counts: Mapped[dict[str, Any]] = mapped_column(PORTABLE_JSON, nullable=False, default=dict)
    result: Mapped[dict[str, Any] | None] = mapped_column(PORTABLE_JSON)
    claimed_by: Mapped[str | None] = mapped_column(String(128))
    heartbeat_at: Mapped[Any] = mapped_column(DateTime(timezone=True), nullable=True)
    published_at: Mapped[Any] = mapped_column(DateTime(timezone=True), nullable=True)
    created_at: Mapped[Any] = mapped_column(DateTime(timezone=True), nullable=False)
    updated_at: Mapped[Any] = mapped_column(DateTime(timezone=True), nullable=False)
    finished_at: Mapped[Any] = mapped_column(DateTime(timezone=True), nullable=True)
    __table_args__ = (Index("ix_jobs_state", "state"), Index("ix_jobs_device_id", "device_id"))


class UploadRow(Base):
    """A tus upload: its declared length, the offset received so far, its metadata, and
    where the bytes go (an S3 multipart upload with its parts, or a local file)."""

    __tablename__ = "uploads"
    upload_id: Mapped[str] = mapped_column(String(64), primary_key=True)
    key_id: Mapped[str | None] = mapped_column(String(32))
    device_id: Mapped[str] = mapped_column(String(128), nullable=False, default="")
    length: Mapped[int] = mapped_column(BigInteger, nullable=False)
    offset: Mapped[int] = mapped_column(BigInteger, nullable=False, default=0)
    stored: Mapped[int] = mapped_column(BigInteger, nullable=False, default=0)  # in parts
    meta: Mapped[dict[str, Any]] = mapped_column(PORTABLE_JSON, nullable=False, default=dict)
    session_id: Mapped[str] = mapped_column(String(64), nullable=False)
    sha256: Mapped[str] = mapped_column(String(64), nullable=False)
    state: Mapped[str] = mapped_column(String(16), nullable=False)
    blob_key: Mapped[str] = mapped_column(Text, nullable=False)
    multipart_id: Mapped[str | None] = mapped_column(Text)
    parts: Mapped[list[Any]] = mapped_column(PORTABLE_JSON, nullable=False, default=list)
    job_id: Mapped[str | None] = mapped_column(String(64))
    created_at: Mapped[Any] = mapped_column(DateTime(timezone=True), nullable=False)
    updated_at: Mapped[Any] = mapped_column(DateTime(timezone=True), nullable=False)
    expires_at: Mapped[Any] = mapped_column(DateTime(timezone=True), nullable=False)
    __table_args__ = (Index("ix_uploads_state", "state"),)


class EvidenceRow(Base):
    """One applied session's evidence (unique per session: a retried job cannot count twice):
    its region and where it looked; its observations are rows of ``observations``."""

    __tablename__ = "session_evidence"
    session_id: Mapped[str] = mapped_column(String(64), primary_key=True)
    t_ns: Mapped[int] = mapped_column(BigInteger, nullable=False)
    min_lat: Mapped[float] = mapped_column(Float, nullable=False)
    min_lon: Mapped[float] = mapped_column(Float, nullable=False)
    max_lat: Mapped[float] = mapped_column(Float, nullable=False)
    max_lon: Mapped[float] = mapped_column(Float, nullable=False)
    views: Mapped[bytes | None] = mapped_column(LargeBinary)
    visible_ids: Mapped[list[str]] = mapped_column(JSONB, nullable=False, default=list)
    # the session check's verdict in the last replay or incremental step (hdmap.store.
    # incremental): a quarantined session contributes nothing
    quarantined: Mapped[bool] = mapped_column(Boolean, nullable=False, default=False,
                                              server_default=false())
    __table_args__ = (Index("ix_session_evidence_min_lat", "min_lat", "max_lat",
                            "min_lon", "max_lon"),
                      Index("ix_session_evidence_t_ns", "t_ns", "session_id"))


class MatchedConfidenceRow(Base):
    """Per session, the mean confidence of each observation it matched to a surveyed object
    (by class): what ``promote``'s confidence floor is made of (hdmap.store.incremental)."""

    __tablename__ = "matched_confidences"
    id: Mapped[int] = mapped_column(BigInteger, primary_key=True, autoincrement=True)
    session_id: Mapped[str] = mapped_column(ForeignKey("session_evidence.session_id"),
                                            nullable=False)
    cls: Mapped[str] = mapped_column(String(64), nullable=False)
    confidence: Mapped[float] = mapped_column(Float, nullable=False)
    __table_args__ = (Index("ix_matched_confidences_session_id", "session_id"),
                      Index("ix_matched_confidences_cls", "cls"))


class ObjectSessionRow(Base):
    """One session that saw (``kind`` 'seen') or missed ('missed') one map object: the
    objects' ``seen_by`` / ``missed_by`` sets (what makes an apply idempotent), as rows so
    that the incremental apply appends a session instead of rewriting every list."""

    __tablename__ = "object_sessions"
    object_id: Mapped[str] = mapped_column(String(128), primary_key=True)
    kind: Mapped[str] = mapped_column(String(8), primary_key=True)
    session_id: Mapped[str] = mapped_column(String(64), primary_key=True)
    __table_args__ = (Index("ix_object_sessions_session_id", "session_id"),)


class EngineStateRow(Base):
    """The engine's kept state (hdmap.store.incremental): ``model`` the frozen detection
    model (JSON), ``rejections`` the fingerprint of the rejections of the last apply."""

    __tablename__ = "engine_state"
    key: Mapped[str] = mapped_column(String(64), primary_key=True)
    value: Mapped[str] = mapped_column(Text, nullable=False)


class FacingCacheRow(Base):
    """Which sessions faced a pending cluster's point (``key``: class and position), up to
    the session ``(t_ns, session_id)``: the incremental apply then tests only later ones."""

    __tablename__ = "facing_cache"
    key: Mapped[str] = mapped_column(Text, primary_key=True)
    sessions: Mapped[list[str]] = mapped_column(JSONB, nullable=False)
    t_ns: Mapped[int] = mapped_column(BigInteger, nullable=False)
    session_id: Mapped[str] = mapped_column(String(64), nullable=False)


class ObservationRow(Base):
    """Per-session observations (one object seen by one session)."""

    __tablename__ = "observations"
    obs_id: Mapped[str] = mapped_column(String(160), primary_key=True)
    session_id: Mapped[str] = mapped_column(ForeignKey("session_evidence.session_id"),
                                            nullable=False)
    cls: Mapped[str] = mapped_column(String(64), nullable=False)
    geom: Mapped[Any] = mapped_column(point(), nullable=False)
    t_ns: Mapped[int] = mapped_column(BigInteger, nullable=False)
    payload: Mapped[dict[str, Any]] = mapped_column(JSONB, nullable=False)
    __table_args__ = (Index("ix_observations_session_id", "session_id"),
                      Index("ix_observations_geom", "geom", postgresql_using="gist"))


class CandidateRow(Base):
    """Pending candidates: observations not yet supported by enough sessions."""

    __tablename__ = "candidates"
    obs_id: Mapped[str] = mapped_column(String(160), primary_key=True)
    session_id: Mapped[str] = mapped_column(String(64), nullable=False)
    cls: Mapped[str] = mapped_column(String(64), nullable=False)
    geom: Mapped[Any] = mapped_column(point(), nullable=False)
    payload: Mapped[dict[str, Any]] = mapped_column(JSONB, nullable=False)
    __table_args__ = (Index("ix_candidates_geom", "geom", postgresql_using="gist"),)


class RevisionRow(Base):
    """The history: one revision per applied session (numbered in the order applied)."""

    __tablename__ = "map_revisions"
    revision: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    session_id: Mapped[str] = mapped_column(String(64), nullable=False, unique=True)
    t_ns: Mapped[int] = mapped_column(BigInteger, nullable=False)
    applied_ns: Mapped[int] = mapped_column(BigInteger, nullable=False)
    n_adds: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    n_deletes: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    n_keeps: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    n_moves: Mapped[int] = mapped_column(Integer, nullable=False, default=0, server_default="0")
    __table_args__ = (Index("ix_map_revisions_applied_ns", "applied_ns"),)


NOT_KEEP = "kind <> 'keep'"  # the partial index's predicate; queries without keeps say it


class ChangeRow(Base):
    """What each revision changed, one row per object it touched: ``kind`` add / delete /
    move / keep / update (``hdmap.mapping.history``), the position before and after (null
    where the object was not active), ``geom`` the change's place (after, or before for a
    delete; GiST), and the evidence (sessions, support, misses, first / last seen,
    confidence)."""

    __tablename__ = "map_changes"
    change_id: Mapped[int] = mapped_column(BigInteger, primary_key=True, autoincrement=True)
    revision: Mapped[int] = mapped_column(ForeignKey("map_revisions.revision"), nullable=False)
    object_id: Mapped[str] = mapped_column(String(128), nullable=False)
    kind: Mapped[str] = mapped_column(String(16), nullable=False)
    cls: Mapped[str | None] = mapped_column(String(64))
    geom: Mapped[Any] = mapped_column(point(True), nullable=True)
    before_geom: Mapped[Any] = mapped_column(point(True), nullable=True,
                                             info=on_sqlite("b_lat", "b_lon", "b_h"))
    after_geom: Mapped[Any] = mapped_column(point(True), nullable=True,
                                            info=on_sqlite("a_lat", "a_lon", "a_h"))
    evidence: Mapped[dict[str, Any]] = mapped_column(JSONB, nullable=False, default=dict,
                                                     server_default="{}")
    __table_args__ = (Index("ix_map_changes_revision", "revision"),
                      Index("ix_map_changes_object_id", "object_id"),
                      # the place of the changes a map's users see: keeps (96 % of the rows,
                      # one an object a session saw) are found by object and by revision
                      Index("ix_map_changes_geom", "geom", postgresql_using="gist",
                            postgresql_where=text(NOT_KEEP), sqlite_where=text(NOT_KEEP)))


class ProposalRow(Base):
    """A map change put to review (one per add / delete / move): ``status`` pending ->
    accepted / rejected (a reviewer), or auto_applied (the policy); reopen sends it back to
    pending. ``version`` grows with each decision (the ETag that ``If-Match`` must name).
    ``decided_by``: the last decision's reviewer; ``feedback``: while an add or a delete is
    rejected, what the engine learns from it (class, position, the sessions behind it)."""

    __tablename__ = "change_proposals"
    proposal_id: Mapped[int] = mapped_column(BigInteger, primary_key=True, autoincrement=True)
    change_id: Mapped[int] = mapped_column(ForeignKey("map_changes.change_id"), nullable=False,
                                           unique=True)
    revision: Mapped[int] = mapped_column(Integer, nullable=False)
    kind: Mapped[str] = mapped_column(String(16), nullable=False)
    object_id: Mapped[str] = mapped_column(String(128), nullable=False)
    status: Mapped[str] = mapped_column(String(16), nullable=False)
    version: Mapped[int] = mapped_column(Integer, nullable=False, default=1)
    comment: Mapped[str | None] = mapped_column(Text)
    created_ns: Mapped[int] = mapped_column(BigInteger, nullable=False)
    decided_ns: Mapped[int | None] = mapped_column(BigInteger)
    decided_by: Mapped[str | None] = mapped_column(String(64))
    feedback: Mapped[Any] = mapped_column(JSONB, nullable=True)
    __table_args__ = (Index("ix_change_proposals_status", "status"),
                      Index("ix_change_proposals_object_id", "object_id"))


class ReviewDecisionRow(Base):
    """Every decision on a proposal: who (key id, or ``policy``), what, the comment, when."""

    __tablename__ = "review_decisions"
    decision_id: Mapped[int] = mapped_column(BigInteger, primary_key=True, autoincrement=True)
    proposal_id: Mapped[int] = mapped_column(ForeignKey("change_proposals.proposal_id"),
                                             nullable=False)
    action: Mapped[str] = mapped_column(String(16), nullable=False)
    from_status: Mapped[str | None] = mapped_column(String(16))
    to_status: Mapped[str] = mapped_column(String(16), nullable=False)
    comment: Mapped[str] = mapped_column(Text, nullable=False, default="")
    reviewer: Mapped[str] = mapped_column(String(64), nullable=False)
    decided_ns: Mapped[int] = mapped_column(BigInteger, nullable=False)
    __table_args__ = (Index("ix_review_decisions_proposal_id", "proposal_id"),)


class ApiKeyRow(Base):
    """API keys, stored hashed (sha256 of the secret); the key itself is shown once.
    ``role``: device (uploads, its own sessions and jobs), analyst, admin."""

    __tablename__ = "api_keys"
    key_id: Mapped[str] = mapped_column(String(32), primary_key=True)
    name: Mapped[str] = mapped_column(String(128), nullable=False)
    role: Mapped[str] = mapped_column(String(16), nullable=False)
    device_id: Mapped[str | None] = mapped_column(String(128))
    key_hash: Mapped[str] = mapped_column(String(64), nullable=False, unique=True)
    created_at: Mapped[Any] = mapped_column(DateTime(timezone=True), nullable=False)
    revoked_at: Mapped[Any] = mapped_column(DateTime(timezone=True), nullable=True)


SERVICE_TABLES = ("sessions", "jobs", "uploads", "api_keys")  # the rest: the map store's


metadata = Base.metadata
