"""The viewer on a large map: standalone file size, render time, and the time headless Chromium
takes to load and draw it (Debian's /usr/bin/chromium driven by playwright).

    .venv/bin/python scripts/bench_viewer.py [--objects 10000] [--changes 1000] [--sessions 20]
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from hdmap.mapping.types import CLASSES
from hdmap.viewer import render_standalone

LON0, LAT0 = -114.0745, 51.0450


def synthetic(n_objects: int, n_changes: int, n_sessions: int,
              seed: int = 0) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    rng = np.random.default_rng(seed)
    lon = LON0 + rng.uniform(0, 0.03, n_objects)
    lat = LAT0 + rng.uniform(0, 0.02, n_objects)
    cls = rng.integers(len(CLASSES), size=n_objects)
    objects = [{"type": "Feature", "id": f"obj-{i}",
                "geometry": {"type": "Point", "coordinates": [lon[i], lat[i], 1031.0]},
                "properties": {"class": CLASSES[cls[i]], "status": "active", "source": "survey",
                               "first_seen": "2026-05-01T10:00:00Z",
                               "last_seen": "2026-05-02T10:00:00Z", "support": 3, "misses": 0,
                               "revision": 1, "seen_by": [f"s{i % max(n_sessions, 1)}"],
                               "missed_by": [], "review_state": None}}
               for i in range(n_objects)]
    changes = [{"type": "Feature", "id": str(i),
                "geometry": {"type": "Point", "coordinates": [lon[i], lat[i], 1031.0]},
                "properties": {"action": ("add", "delete", "move")[i % 3],
                               "object_id": f"obj-{i}", "class": CLASSES[cls[i]],
                               "before": {"lon": lon[i] - 2e-5, "lat": lat[i], "h": 1031.0},
                               "after": {"lon": lon[i], "lat": lat[i], "h": 1031.0},
                               "evidence": {"sessions": ["s0"], "support": 3, "misses": 0,
                                            "first_seen": "2026-05-01T10:00:00Z",
                                            "last_seen": "2026-05-01T10:00:00Z",
                                            "confidence": 0.9},
                               "revision": 2, "session_id": "s0", "review_state": "pending",
                               "proposal_id": i, "time": "2026-05-02T10:05:00Z"}}
               for i in range(min(n_changes, n_objects))]
    sessions = []
    for s in range(n_sessions):
        t = np.linspace(0, 2 * math.pi, 600)
        coords = [[LON0 + 0.015 + 0.012 * math.cos(a + s), LAT0 + 0.01 + 0.008 * math.sin(a),
                   1031.0] for a in t]
        sessions.append({"type": "Feature", "id": f"s{s}",
                         "geometry": {"type": "LineString", "coordinates": coords},
                         "properties": {"device_id": f"phone-{s}",
                                        "start": "2026-05-01T10:00:00Z",
                                        "end": "2026-05-01T10:10:00Z", "job_id": f"j{s}",
                                        "job_state": "succeeded"}})

    def fc(features: list[dict[str, Any]]) -> dict[str, Any]:
        return {"type": "FeatureCollection", "features": features}

    return fc(objects), fc(changes), fc(sessions)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--objects", type=int, default=10_000)
    ap.add_argument("--changes", type=int, default=1_000)
    ap.add_argument("--sessions", type=int, default=20)
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    objects, changes, sessions = synthetic(args.objects, args.changes, args.sessions)
    t0 = time.perf_counter()
    html = render_standalone(objects, changes, sessions, title="bench")
    render_s = time.perf_counter() - t0
    empty = len(render_standalone(None, None, None).encode())
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as p:
        path = Path(tmp) / "viewer.html"
        path.write_text(html, encoding="utf-8")
        browser = p.chromium.launch(executable_path=args.chromium, args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1200, "height": 800})
        t0 = time.perf_counter()
        page.goto(path.as_uri())
        page.wait_for_function("window.hdmapViewer !== undefined")
        page.evaluate("window.hdmapViewer.ready")
        load_s = time.perf_counter() - t0
        # in the page: the viewer's own redraw, without the driver's round trips
        filter_s = page.evaluate("""cls => { const t = performance.now();
            window.hdmapViewer.setClassFilter(cls, false);
            return (performance.now() - t) / 1000; }""", CLASSES[0])
        counts = page.evaluate("window.hdmapViewer.counts()")
        browser.close()
    print(f"{args.objects} objects, {args.changes} changes, {args.sessions} sessions x 600 points")
    print(f"standalone file: {len(html.encode()) / 1e6:.2f} MB (empty page {empty / 1e3:.0f} kB), "
          f"rendered in {render_s * 1e3:.0f} ms")
    print(f"Chromium: loaded and drawn in {load_s:.2f} s; one class filter redraws in "
          f"{filter_s * 1e3:.0f} ms; drawn after it: {counts['objects']} objects, "
          f"{counts['changes']} changes, {counts['sessions']} sessions")


if __name__ == "__main__":
    main()
