"""Benchmark the analysts' API over HTTP: OGC API - Features items of ``changes`` and
``objects`` for random 1 km squares of a 1,000,000-object map on PostGIS, through a real
``hdmap serve`` (uvicorn) process on loopback; p50 / p95 per request, and the time of one
full page at ``limit=10000``.

A scratch PostGIS database (dropped afterwards) gets N random objects over a 30 x 30 km area
around Calgary (scripts/bench_store.py's layout: about 1,100 per km^2) imported with COPY,
and one change per object (add, delete or move, spread over 100 revisions) with COPY; then
both tables are clustered on their GiST index (``CLUSTER``, the usual upkeep of a
read-mostly PostGIS table after a bulk load: a 1 km square's rows sit in ~100 pages instead
of ~1,100; ``--no-cluster`` skips it).

Usage: python scripts/bench_api.py [--objects N] [--requests M] [--no-cluster]
                                   [--admin-url URL] [--json]
"""

from __future__ import annotations

import argparse
import io
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import httpx
import numpy as np
from sqlalchemy import text

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_store import ORIGIN, objects
from hdmap.config import load_settings
from hdmap.geo.geodesy import geodetic_from_enu
from hdmap.mapping.types import MapObject
from hdmap.service.context import AppContext
from hdmap.service.keys import create_key
from hdmap.store.migrate import upgrade
from hdmap.store.postgis import PostgisMapStore, make_engine

REVISIONS = 100
ACTIONS = ("add", "delete", "move")


def _pct(v: list[float]) -> tuple[float, float]:
    return float(np.percentile(v, 50)), float(np.percentile(v, 95))


def import_changes(pg: PostgisMapStore, objs: list[MapObject], seed: int = 2) -> None:
    """One change per object, COPY'd: revisions 1..100, actions add / delete / move."""
    rng = np.random.default_rng(seed)
    with pg.engine.begin() as c:
        for r in range(1, REVISIONS + 1):
            c.execute(text("INSERT INTO map_revisions (session_id, t_ns, applied_ns, n_adds, "
                           "n_deletes, n_keeps, n_moves) VALUES (:s, :t, :at, 0, 0, 0, 0)"),
                      {"s": f"bench-{r:03d}", "t": r * 10**9,
                       "at": time.time_ns() - (REVISIONS - r) * 60 * 10**9})
    rev = rng.integers(1, REVISIONS + 1, len(objs))
    act = rng.integers(0, 3, len(objs))
    buf = io.StringIO()
    for o, r, a in zip(objs, rev, act, strict=True):
        lat, lon, h = o.llh
        p = f"SRID=4326;POINT Z ({lon!r} {lat!r} {h!r})"
        before = r"\N" if a == 0 else f"SRID=4326;POINT Z ({lon + 3e-5!r} {lat!r} {h!r})"
        after = r"\N" if a == 1 else p
        ev = json.dumps({"sessions": [f"bench-{r:03d}"], "support": 3, "misses": 0,
                         "first_seen_ns": int(r) * 10**9, "last_seen_ns": int(r) * 10**9,
                         "confidence": 0.8})
        buf.write(f"{r}\t{o.object_id}\t{ACTIONS[a]}\t{o.cls}\t{p}\t{before}\t{after}\t{ev}\n")
    buf.seek(0)
    with pg.engine.begin() as c:
        raw = c.connection.driver_connection
        assert raw is not None
        with raw.cursor() as cur, cur.copy(
                "COPY map_changes (revision, object_id, kind, cls, geom, before_geom, "
                "after_geom, evidence) FROM STDIN") as cp:
            while chunk := buf.read(1 << 20):
                cp.write(chunk)
        c.execute(text("ANALYZE map_changes"))
        c.execute(text("ANALYZE map_objects"))
        c.execute(text("ANALYZE map_revisions"))


def squares(m: int, side_m: float, seed: int = 1) -> list[str]:
    """``m`` random squares of ``side_m`` inside the map, as CRS84 bbox strings."""
    rng = np.random.default_rng(seed)
    half = side_m / 2
    out = []
    for e, n in rng.uniform(-14_000, 14_000, (m, 2)):
        lo = geodetic_from_enu(np.array([e - half, n - half, 0.0]), ORIGIN)
        hi = geodetic_from_enu(np.array([e + half, n + half, 0.0]), ORIGIN)
        out.append(f"{lo[1]:.7f},{lo[0]:.7f},{hi[1]:.7f},{hi[0]:.7f}")
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--objects", type=int, default=1_000_000)
    ap.add_argument("--requests", type=int, default=300)
    ap.add_argument("--pages", type=int, default=10)
    ap.add_argument("--admin-url", default="postgresql://postgres@127.0.0.1:5432/postgres")
    ap.add_argument("--no-cluster", action="store_true")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    out: dict[str, float | int] = {"objects": a.objects, "requests": a.requests}
    name = f"hdmap_bench_api_{uuid.uuid4().hex[:8]}"
    admin = make_engine(a.admin_url).execution_options(isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(text(f'CREATE DATABASE "{name}"'))
    url = a.admin_url.rsplit("/", 1)[0] + "/" + name
    proc = None
    try:
        upgrade(url)
        pg = PostgisMapStore(url)
        objs = objects(a.objects)
        t = time.perf_counter()
        pg.import_objects(objs)
        import_changes(pg, objs)
        out["import_s"] = round(time.perf_counter() - t, 1)
        out["clustered"] = int(not a.no_cluster)
        if not a.no_cluster:
            t = time.perf_counter()
            with pg.engine.begin() as c:
                # map_changes' place index is partial (no keeps), which CLUSTER cannot use:
                # the rows are ordered by a full one made for it, then dropped
                c.execute(text("CREATE INDEX ix_bench_changes_geom ON map_changes USING gist "
                               "(geom)"))
                for table, ix in (("map_changes", "ix_bench_changes_geom"),
                                  ("map_objects", "ix_map_objects_geom")):
                    c.execute(text(f"CLUSTER {table} USING {ix}"))
                    c.execute(text(f"ANALYZE {table}"))
                c.execute(text("DROP INDEX ix_bench_changes_geom"))
            out["cluster_s"] = round(time.perf_counter() - t, 1)
        del objs
        tmp = Path(tempfile.mkdtemp(prefix="hdmap-bench-api-"))
        ctx = AppContext(load_settings(data_dir=tmp, map_url=url))
        key = create_key(ctx.engine, "analyst")[1]
        port = _free_port()
        env = {**os.environ, "HDMAP_MAP_URL": url, "HDMAP_DATA_DIR": str(tmp),
               "HDMAP_RATE_LIMIT_PER_MINUTE": "100000000", "HDMAP_LOG_LEVEL": "warning"}
        proc = subprocess.Popen([sys.executable, "-m", "hdmap", "serve", "--host", "127.0.0.1",
                                 "--port", str(port), "--workers", "0", "--data-dir", str(tmp)],
                                env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        base = f"http://127.0.0.1:{port}/v1/collections"
        client = httpx.Client(headers={"Authorization": f"Bearer {key}"}, timeout=120)
        for _ in range(300):
            try:
                if client.get(f"http://127.0.0.1:{port}/healthz").status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.1)
        boxes = squares(a.requests, 1000.0)
        for coll in ("changes", "objects"):
            client.get(f"{base}/{coll}/items", params={"bbox": boxes[0]})  # warm up
            times, matched = [], []
            for b in boxes:
                t = time.perf_counter()
                r = client.get(f"{base}/{coll}/items", params={"bbox": b})
                times.append((time.perf_counter() - t) * 1000)
                assert r.status_code == 200, r.text
                matched.append(r.json()["numberMatched"])
            out[f"{coll}_1km_p50_ms"], out[f"{coll}_1km_p95_ms"] = (
                round(x, 1) for x in _pct(times))
            out[f"{coll}_1km_mean_matched"] = round(float(np.mean(matched)), 1)
            # one full page: limit=10000 over a 3.5 km square (about 13,000 matched)
            big = squares(a.pages, 3500.0, seed=3)
            times, returned = [], []
            for b in big:
                t = time.perf_counter()
                r = client.get(f"{base}/{coll}/items", params={"bbox": b, "limit": 10000})
                times.append((time.perf_counter() - t) * 1000)
                returned.append(r.json()["numberReturned"])
            out[f"{coll}_page10000_p50_ms"] = round(_pct(times)[0], 1)
            out[f"{coll}_page10000_returned"] = int(np.min(returned))
            out[f"{coll}_page10000_bytes"] = len(r.content)
            # and the first page of the whole map (numberMatched counts all N)
            t = time.perf_counter()
            r = client.get(f"{base}/{coll}/items", params={"limit": 10000})
            out[f"{coll}_page10000_whole_map_ms"] = round((time.perf_counter() - t) * 1000, 1)
        client.close()
        pg.engine.dispose()
        ctx.engine.dispose()
    finally:
        if proc is not None:
            proc.terminate()
            proc.wait(timeout=30)
        with admin.connect() as c:
            c.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    if a.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:>32}: {v}")


if __name__ == "__main__":
    main()
