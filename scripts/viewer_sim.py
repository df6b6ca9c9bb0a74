"""A standalone viewer file of a simulated run, with no service: the pipeline (oracle
perception) over a simulation's bundles against its survey map held in memory, drawn with
hdmap.viewer.render_standalone; optionally a screenshot in headless Chromium.

    .venv/bin/hdmap sim --out /tmp/sim --sessions 10 --no-render
    .venv/bin/python scripts/viewer_sim.py /tmp/sim --out /tmp/sim/viewer.html \
        [--screenshot docs/img/viewer.png]

The changes here are each session's adds and deletes as the engine applied them
(review_state "auto_applied"); the objects carry, as `observations`, the positions of the
sessions' observations of their class within 3 m.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from hdmap.lab.sim.oracle import OraclePerception
from hdmap.lab.sim.truth import load_cameras, load_world, map_objects
from hdmap.mapping.types import ADDED_PREFIX, MapObject, Observation
from hdmap.pipeline.run import process_bundle
from hdmap.store.memory import MemoryMapStore
from hdmap.viewer import render_standalone

NEAR_M = 3.0


def rfc3339(t_ns: int | None) -> str | None:
    if t_ns is None:
        return None
    return datetime.fromtimestamp(t_ns / 1e9, UTC).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


def fc(features: list[dict[str, Any]]) -> dict[str, Any]:
    return {"type": "FeatureCollection", "features": features}


def trajectory(bundle: Path, every: int = 10) -> tuple[list[list[float]], int, int]:
    with (bundle / "gnss.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    coords = [[float(r["lon_deg"]), float(r["lat_deg"]), float(r["height_m"])]
              for r in rows[::every]]
    return coords, int(rows[0]["t_ns"]), int(rows[-1]["t_ns"])


def near(o: MapObject, observations: list[Observation]) -> list[list[float]]:
    lat0, lon0 = o.llh[0], o.llh[1]
    k = math.cos(math.radians(lat0))
    out = []
    for q in observations:
        dn = (q.llh[0] - lat0) * 111_195.0
        de = (q.llh[1] - lon0) * 111_195.0 * k
        if q.cls == o.cls and math.hypot(dn, de) <= NEAR_M:
            out.append([q.llh[1], q.llh[0], q.llh[2]])
    return out


def build(sim_dir: Path) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    world = load_world(sim_dir)
    port = OraclePerception(world, load_cameras(sim_dir))
    store = MemoryMapStore(map_objects(sim_dir / "truth" / "hdmap_before.geojson"))
    bundles = sorted((sim_dir / "bundles").iterdir(),
                     key=lambda p: (json.loads((p / "manifest.json").read_text())[
                         "start_time_utc"], p.name))
    sessions, made, observations = [], [], []
    for b in bundles:
        manifest = json.loads((b / "manifest.json").read_text())
        coords, t0, t1 = trajectory(b)
        r = process_bundle(b, port, store)
        observations += r.observations
        made.append((r, rfc3339(t1)))
        sessions.append({"type": "Feature", "id": r.session_id,
                         "geometry": {"type": "LineString", "coordinates": coords},
                         "properties": {"device_id": manifest["device"]["id"],
                                        "start": rfc3339(t0), "end": rfc3339(t1),
                                        "job_id": None, "job_state": "succeeded"}})
    final = {o.object_id: o for o in store.all_objects()}
    objects = [{"type": "Feature", "id": o.object_id,
                "geometry": {"type": "Point", "coordinates": [o.llh[1], o.llh[0], o.llh[2]]},
                "properties": {"class": o.cls, "status": o.status,
                               "source": "phone" if o.object_id.startswith(ADDED_PREFIX)
                               else "survey",
                               "first_seen": rfc3339(o.first_seen_ns),
                               "last_seen": rfc3339(o.last_seen_ns), "support": o.support,
                               "misses": o.misses, "revision": None,
                               "seen_by": sorted(o.seen_by), "missed_by": sorted(o.missed_by),
                               "review_state": None, "observations": near(o, observations)}}
               for o in final.values()]
    changes = []
    for rev, (r, t_end) in enumerate(made, start=1):
        for action, ids in (("add", r.adds), ("delete", r.deletes)):
            for oid in ids:
                o = final.get(oid)
                if o is None:
                    continue
                pos = {"lon": o.llh[1], "lat": o.llh[0], "h": o.llh[2]}
                changes.append({
                    "type": "Feature", "id": str(len(changes) + 1),
                    "geometry": {"type": "Point", "coordinates": [pos["lon"], pos["lat"],
                                                                  pos["h"]]},
                    "properties": {
                        "action": action, "object_id": oid, "class": o.cls,
                        "before": pos if action == "delete" else None,
                        "after": pos if action == "add" else None,
                        "evidence": {"sessions": sorted(o.seen_by | o.missed_by),
                                     "support": o.support, "misses": o.misses,
                                     "first_seen": rfc3339(o.first_seen_ns),
                                     "last_seen": rfc3339(o.last_seen_ns), "confidence": None},
                        "revision": rev, "session_id": r.session_id,
                        "review_state": "auto_applied", "proposal_id": None, "time": t_end}})
    return fc(objects), fc(changes), fc(sessions)


def screenshot(html_path: Path, png: Path, select: str | None, zoom: float | None) -> None:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1280, "height": 760})
        page.goto(html_path.resolve().as_uri())
        page.evaluate("window.hdmapViewer.ready")
        if select:
            page.evaluate("id => window.hdmapViewer.select('objects', id)", select)
            if zoom is not None:
                page.evaluate("""([id, z]) => { const v = window.hdmapViewer;
                    const m = document.querySelector(`[data-layer="objects"][data-id="${id}"]`);
                    const b = m.getBoundingClientRect();
                    const c = v.map.containerPointToLatLng([b.x + b.width / 2, b.y + b.height / 2]);
                    v.map.setView(c, z, {animate: false}); }""", [select, zoom])
        png.parent.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(png))
        browser.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sim_dir", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--screenshot", type=Path)
    ap.add_argument("--select", help="an object id to show in the evidence panel")
    ap.add_argument("--zoom", type=float, help="with --select: zoom there (Leaflet zoom level)")
    args = ap.parse_args()
    objects, changes, sessions = build(args.sim_dir)
    html = render_standalone(objects, changes, sessions, title=f"hdmap: {args.sim_dir.name}")
    args.out.write_text(html, encoding="utf-8")
    n = {a: sum(c["properties"]["action"] == a for c in changes["features"])
         for a in ("add", "delete")}
    print(f"{args.out}: {len(objects['features'])} objects, {n['add']} adds, {n['delete']} "
          f"deletes, {len(sessions['features'])} sessions ({len(html) / 1e6:.1f} MB)")
    if args.screenshot:
        screenshot(args.out, args.screenshot, args.select, args.zoom)


if __name__ == "__main__":
    main()
