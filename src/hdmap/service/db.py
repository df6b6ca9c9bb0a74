"""The service database (jobs, sessions, uploads, keys): PostgreSQL (migrated with Alembic,
``hdmap db upgrade``) or an embedded SQLite file (tables created here). One transaction
helper that types every database failure (:class:`hdmap.errors.TransientError` for a lost
race, :class:`hdmap.errors.InfraError` for an outage) and retries lost races."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from typing import TypeVar

from sqlalchemy import Connection, Engine, create_engine, event
from sqlalchemy.exc import DBAPIError

from hdmap.errors import InfraError, TransientError

T = TypeVar("T")


def now() -> datetime:
    return datetime.now(UTC)


def as_utc(t: datetime | None) -> datetime | None:
    """SQLite hands timestamps back naive: they were written in UTC."""
    if t is None:
        return None
    return t.astimezone(UTC) if t.tzinfo else t.replace(tzinfo=UTC)


def open_engine(url: str) -> Engine:
    """An engine for the service tables; SQLite files get WAL, a busy timeout and the
    tables (PostgreSQL gets them from the migrations)."""
    if url.startswith("sqlite"):
        Path(url.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(url, connect_args={"timeout": 30}, future=True)

        @event.listens_for(engine, "connect")
        def _pragmas(dbapi_conn: object, _record: object) -> None:
            cur = dbapi_conn.cursor()  # type: ignore[attr-defined]
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA busy_timeout=30000")
            cur.close()

        @event.listens_for(engine, "begin")
        def _begin(conn: Connection) -> None:
            conn.exec_driver_sql("BEGIN IMMEDIATE")  # writers queue instead of deadlocking

        from hdmap.store.schema import SERVICE_TABLES, metadata
        from hdmap.store.sql import detach_after_fork

        with _typed():
            metadata.create_all(engine, tables=[metadata.tables[t] for t in SERVICE_TABLES])
        return detach_after_fork(engine)
    from hdmap.store.sql import make_engine

    return make_engine(url)


@contextmanager
def _typed() -> Iterator[None]:
    try:
        yield
    except DBAPIError as exc:
        typed = classify(exc)
        if typed is exc:
            raise
        raise typed from exc


def classify(exc: DBAPIError) -> Exception:
    from hdmap.store.sql import classify_db_error

    text = str(exc.orig).lower()
    if "database is locked" in text or "database is busy" in text:
        return TransientError(f"service database busy: {exc.orig}")
    typed = classify_db_error(exc)
    if typed is exc and exc.__class__.__name__ == "OperationalError":
        return InfraError(f"service database: {exc.orig}", "infra.database")
    return typed


def transaction(engine: Engine, fn: Callable[[Connection], T], retries: int = 5) -> T:
    """Run ``fn`` in one transaction; a lost race runs it again (with a short backoff)."""
    from hdmap.store.sql import retry_transient

    def once() -> T:
        with _typed(), engine.begin() as conn:
            return fn(conn)

    return retry_transient(once, retries, "run a service transaction", backoff_s=0.02)
