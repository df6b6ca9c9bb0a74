"""Benchmark the map stores: import rate and region fetch latency on a large table.

Creates a scratch PostGIS database (dropped afterwards) and a scratch SQLite file, imports N
random objects over a 30 x 30 km area around Calgary (a 150 m circle holds about 80), then
times `objects_near` (PostGIS: GiST + ST_DWithin on geography) and a 300 m box (SQLite:
indexed lat/lon) at random places.

Usage: python scripts/bench_store.py [--objects N] [--fetches M] [--admin-url URL] [--json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np
from sqlalchemy import text

from hdmap.geo.geodesy import geodetic_from_enu
from hdmap.mapping.types import CLASSES, MapObject
from hdmap.ports import Region
from hdmap.store.migrate import upgrade
from hdmap.store.postgis import PostgisMapStore, make_engine
from hdmap.store.sqlite import SqliteMapStore

ORIGIN = np.array([51.0466, -114.0719, 1048.0])


def objects(n: int, seed: int = 0) -> list[MapObject]:
    rng = np.random.default_rng(seed)
    enu = np.column_stack([rng.uniform(-15_000, 15_000, (n, 2)), rng.uniform(0, 3, n)])
    llh = geodetic_from_enu(enu, ORIGIN)
    cls = rng.integers(0, len(CLASSES), n)
    return [MapObject(f"o{i}", CLASSES[c], (float(p[0]), float(p[1]), float(p[2])))
            for i, (c, p) in enumerate(zip(cls, llh, strict=True))]


def places(m: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    enu = np.column_stack([rng.uniform(-14_000, 14_000, (m, 2)), np.zeros(m)])
    return geodetic_from_enu(enu, ORIGIN)


def _pct(v: list[float]) -> tuple[float, float]:
    return float(np.percentile(v, 50)), float(np.percentile(v, 95))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--objects", type=int, default=1_000_000)
    ap.add_argument("--fetches", type=int, default=500)
    ap.add_argument("--radius", type=float, default=150.0)
    ap.add_argument("--admin-url", default="postgresql://postgres@127.0.0.1:5432/postgres")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    objs = objects(a.objects)
    pts = places(a.fetches)
    out: dict[str, float | int] = {"objects": a.objects, "fetches": a.fetches,
                                   "radius_m": a.radius}
    name = f"hdmap_bench_{uuid.uuid4().hex[:8]}"
    admin = make_engine(a.admin_url).execution_options(isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(text(f'CREATE DATABASE "{name}"'))
    url = a.admin_url.rsplit("/", 1)[0] + "/" + name
    try:
        upgrade(url)
        pg = PostgisMapStore(url)
        t = time.perf_counter()
        pg.import_objects(objs)
        out["import_objects_per_s"] = round(a.objects / (time.perf_counter() - t))
        with pg.engine.begin() as c:
            c.execute(text("ANALYZE map_objects"))
        pg.objects_near(float(pts[0, 0]), float(pts[0, 1]), a.radius)  # warm the pool
        times, found = [], []
        for p in pts:
            t = time.perf_counter()
            found.append(len(pg.objects_near(float(p[0]), float(p[1]), a.radius)))
            times.append((time.perf_counter() - t) * 1000)
        out["fetch_p50_ms"], out["fetch_p95_ms"] = (round(x, 2) for x in _pct(times))
        out["fetch_mean_objects"] = round(float(np.mean(found)), 1)
        pg.engine.dispose()
    finally:
        with admin.connect() as c:
            c.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    with tempfile.TemporaryDirectory() as tmp:
        sq = SqliteMapStore(Path(tmp) / "bench.sqlite")
        t = time.perf_counter()
        sq.import_objects(objs)
        out["sqlite_import_objects_per_s"] = round(a.objects / (time.perf_counter() - t))
        times = []
        for p in pts:
            r = Region.around(float(p[0]), float(p[1]), a.radius)
            t = time.perf_counter()
            sq.objects_in(r)
            times.append((time.perf_counter() - t) * 1000)
        out["sqlite_fetch_p50_ms"], out["sqlite_fetch_p95_ms"] = (round(x, 2)
                                                                  for x in _pct(times))
    if a.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:>28}: {v}")


if __name__ == "__main__":
    main()
