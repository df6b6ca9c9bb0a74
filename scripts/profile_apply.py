"""Where an incremental apply's time goes after N sessions (SQLite): the perceived drives of
``scripts/bench_apply.py`` (its ``--work`` folder, reused), the first N applied to a fresh
store, 10 more to warm it, then M applies measured twice over: under cProfile (the
functions, by cumulative time) and with every SQL statement timed through a wrapped
connection (ms an apply, calls an apply). Run it at two N side by side to see what grows:

    python scripts/profile_apply.py --at 90 --work /tmp/bench_incr
    python scripts/profile_apply.py --at 1000 --work /tmp/bench_incr

Usage: python scripts/profile_apply.py [--at N] [--measure M] [--sessions S] [--duration D]
       [--seed K] [--work DIR] [--top T]
"""

from __future__ import annotations

import argparse
import collections
import cProfile
import pstats
import sqlite3
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_apply
import hdmap.store.sqlite_tx as sqlite_tx
from hdmap.lab.sim.truth import map_objects
from hdmap.mapping.types import Params
from hdmap.pipeline.run import PipelineOptions, map_perceived
from hdmap.store.open import open_store

TIMES: collections.Counter[str] = collections.Counter()
CALLS: collections.Counter[str] = collections.Counter()


class TimedConnection:
    """A sqlite3 connection whose ``execute`` / ``executemany`` time themselves (a SELECT's
    rows are fetched inside the timing)."""

    def __init__(self, c: sqlite3.Connection) -> None:
        self._c = c

    def __getattr__(self, name: str) -> Any:
        return getattr(self._c, name)

    def execute(self, sql: str, *args: Any) -> Any:
        t0 = time.perf_counter()
        cur = self._c.execute(sql, *args)
        rows = Rows(cur.fetchall()) if sql.lstrip().upper().startswith("SELECT") else None
        TIMES[sql[:72]] += time.perf_counter() - t0
        CALLS[sql[:72]] += 1
        return cur if rows is None else rows

    def executemany(self, sql: str, rows: Any) -> Any:
        rows = list(rows)
        t0 = time.perf_counter()
        cur = self._c.executemany(sql, rows)
        TIMES["MANY " + sql[:67]] += time.perf_counter() - t0
        CALLS["MANY " + sql[:67]] += 1
        return cur


class Rows(list[Any]):
    """Fetched rows that answer as a cursor does."""

    def fetchone(self) -> Any:
        return self[0] if self else None

    def fetchall(self) -> list[Any]:
        return list(self)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--at", type=int, default=100, help="sessions applied before measuring")
    ap.add_argument("--measure", type=int, default=30, help="applies measured")
    ap.add_argument("--sessions", type=int, default=150, help="distinct drives (bench_apply's)")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=97)
    ap.add_argument("--work", type=Path, default=Path("/tmp/bench_incr"))
    ap.add_argument("--top", type=int, default=25)
    a = ap.parse_args()

    def say(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    drives = bench_apply.perceived(a.work, a.sessions, a.duration, a.seed, say)
    todo = bench_apply.repeated(drives, a.at + 10 + 2 * a.measure)
    opts = PipelineOptions(params=Params(delete_rule="evidence", apply_mode="incremental"))
    db = a.work / f"profile-{a.at}.sqlite"
    db.unlink(missing_ok=True)
    store = open_store(f"sqlite:///{db}")
    store.import_objects(map_objects(a.work / "sim" / "truth" / "hdmap_before.geojson"))
    for i, p in enumerate(todo[:a.at + 10], start=1):
        if i % 100 == 0:
            say(f"applied {i}")
        map_perceived(p, store, opts)
    first, second = todo[a.at + 10:a.at + 10 + a.measure], todo[a.at + 10 + a.measure:]
    prof = cProfile.Profile()
    applies = []
    for p in first:
        prof.enable()
        r = map_perceived(p, store, opts)
        prof.disable()
        applies.append(1000 * r.timings_s.get("apply", 0.0))
    print(f"applies {a.at + 11}-{a.at + 10 + a.measure} under cProfile, ms: "
          f"{[round(x) for x in applies]}")
    pstats.Stats(prof).sort_stats("cumulative").print_stats(a.top)
    plain = sqlite_tx.SqliteTx.__init__

    def timed(self: sqlite_tx.SqliteTx, conn: sqlite3.Connection) -> None:
        plain(self, TimedConnection(conn))  # type: ignore[arg-type]

    sqlite_tx.SqliteTx.__init__ = timed  # type: ignore[method-assign]
    for p in second:
        map_perceived(p, store, opts)
    print(f"SQL statements over applies {a.at + 11 + a.measure}-{a.at + 10 + 2 * a.measure}:")
    for sql, s in TIMES.most_common(a.top):
        print(f"{1000 * s / len(second):8.2f} ms an apply {CALLS[sql] / len(second):6.1f} "
              f"calls  {sql}")


if __name__ == "__main__":
    main()
