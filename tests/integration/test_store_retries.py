"""Lost races are retried inside the store; outages are typed for the task's backoff; bugs
surface. On a real PostgreSQL: a real deadlock (40P01), a real serialisation failure
(40001) and a lock wait past ``lock_timeout`` (55P03) are ``TransientError``; a server that
is not there is ``InfraError``; a syntax error stays itself. ``PostgisMapStore.apply`` whose
first tries time out on a tile lock held elsewhere retries and applies once. On SQLite a
write lock held past the store's timeout is ``TransientError`` and ``apply`` succeeds once
the lock is gone."""

from __future__ import annotations

import sqlite3
import threading
import time
from pathlib import Path

import pytest
from sqlalchemy import event, text
from sqlalchemy.exc import DBAPIError

from hdmap.errors import InfraError, TransientError
from hdmap.mapping.types import Params
from hdmap.store.postgis import PostgisMapStore, classify_db_error, make_engine
from hdmap.store.postgis_tx import tiles
from hdmap.store.sqlite import SqliteMapStore
from tests.integration import scene
from tests.integration.conftest import empty_pg

pytestmark = pytest.mark.integration


def _caught(fn) -> DBAPIError:  # type: ignore[no-untyped-def]
    with pytest.raises(DBAPIError) as err:
        fn()
    return err.value


def test_classify_real_postgres_errors(pg_url: str) -> None:
    eng = make_engine(pg_url)
    with eng.begin() as c:
        c.execute(text("DROP TABLE IF EXISTS race; CREATE TABLE race (k int PRIMARY KEY, "
                       "v int); INSERT INTO race VALUES (1, 0), (2, 0)"))
    # a deadlock: two transactions take the rows in opposite orders
    a, b = eng.connect(), eng.connect()
    ta, tb = a.begin(), b.begin()
    a.execute(text("UPDATE race SET v = 1 WHERE k = 1"))
    b.execute(text("UPDATE race SET v = 1 WHERE k = 2"))
    errors: list[BaseException] = []

    def second() -> None:
        try:
            b.execute(text("UPDATE race SET v = 2 WHERE k = 1"))
        except DBAPIError as exc:
            errors.append(exc)

    t = threading.Thread(target=second)
    t.start()
    time.sleep(0.3)
    try:
        a.execute(text("UPDATE race SET v = 2 WHERE k = 2"))
    except DBAPIError as exc:
        errors.append(exc)
    t.join(10)
    ta.rollback()
    tb.rollback()
    assert len(errors) == 1  # PostgreSQL broke the cycle by failing one of them
    dead = errors[0]
    assert isinstance(dead, DBAPIError) and dead.orig.sqlstate == "40P01"  # type: ignore[union-attr]
    assert isinstance(classify_db_error(dead), TransientError)
    # a serialisation failure: both read, both write, under SERIALIZABLE
    ta = a.begin()
    tb = b.begin()
    for c in (a, b):
        c.execute(text("SET TRANSACTION ISOLATION LEVEL SERIALIZABLE"))
        c.execute(text("SELECT sum(v) FROM race")).scalar()
    a.execute(text("UPDATE race SET v = v + 1 WHERE k = 1"))
    b.execute(text("UPDATE race SET v = v + 1 WHERE k = 2"))
    ta.commit()
    ser = _caught(tb.commit)
    assert ser.orig.sqlstate == "40001"  # type: ignore[union-attr]
    assert isinstance(classify_db_error(ser), TransientError)
    b.rollback()
    # a lock wait past lock_timeout
    ta = a.begin()
    a.execute(text("SELECT pg_advisory_xact_lock(42)"))
    with b.begin():
        b.execute(text("SET LOCAL lock_timeout = '100ms'"))
        lock = _caught(lambda: b.execute(text("SELECT pg_advisory_xact_lock(42)")))
    ta.rollback()
    assert lock.orig.sqlstate == "55P03"  # type: ignore[union-attr]
    assert isinstance(classify_db_error(lock), TransientError)
    # a bug of ours is not retried: the original error comes back
    bug = _caught(lambda: a.execute(text("SELEC 1")))
    a.rollback()
    assert classify_db_error(bug) is bug
    a.close()
    b.close()
    with eng.begin() as c:
        c.execute(text("DROP TABLE race"))
    eng.dispose()
    # a server that is not there
    gone = make_engine("postgresql://postgres@127.0.0.1:1/postgres")
    down = _caught(lambda: gone.connect())
    typed = classify_db_error(down)
    assert isinstance(typed, InfraError) and typed.code == "infra.database"


def test_postgis_apply_retries_a_lock_timeout_and_applies_once(pg_url: str) -> None:
    empty_pg(pg_url)
    eng = make_engine(pg_url)

    @event.listens_for(eng, "connect")
    def _short_lock_wait(dbapi_conn, _record) -> None:  # type: ignore[no-untyped-def]
        with dbapi_conn.cursor() as cur:
            cur.execute("SET lock_timeout = '150ms'")

    timeouts: list[str] = []

    @event.listens_for(eng, "handle_error")
    def _count(ctx) -> None:  # type: ignore[no-untyped-def]
        timeouts.append(str(getattr(ctx.original_exception, "sqlstate", "")))

    store = PostgisMapStore(eng, retries=8)
    store.import_objects(scene.survey())
    ev = scene.sessions()[0]
    holder = make_engine(pg_url)
    with holder.connect() as h:
        tx = h.begin()
        for key in tiles(scene.region()):
            h.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": key})
        release = threading.Timer(0.5, tx.rollback)
        release.start()
        diff = store.apply(ev, scene.region(), Params())
        release.join()
    assert diff.applied
    assert timeouts and set(timeouts) == {"55P03"}  # at least one try hit the held lock
    again = store.apply(ev, scene.region(), Params())
    assert not again.applied  # applied once: the second time is a no-op
    holder.dispose()
    eng.dispose()


def test_sqlite_lock_past_the_timeout_is_transient_then_apply_succeeds(tmp_path: Path) -> None:
    path = tmp_path / "map.sqlite"
    store = SqliteMapStore(path, timeout_s=0.2)
    store.import_objects(scene.survey())
    before = store.all_objects()
    ev = scene.sessions()[0]
    other = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
    other.execute("BEGIN IMMEDIATE")  # another writer holds the database
    with pytest.raises(TransientError) as err:
        store.apply(ev, scene.region(), Params())
    assert "stayed locked" in str(err.value)
    assert store.all_objects() == before  # nothing written (a reader is not blocked)
    threading.Timer(0.3, lambda: other.execute("ROLLBACK")).start()
    time.sleep(0.05)
    # the first try times out on the lock, the retry gets it
    diff = store.apply(ev, scene.region(), Params(), retries=5)
    assert diff.applied
    other.close()
