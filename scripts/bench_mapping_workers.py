"""Many mapping workers on one PostGIS map (issue 29 item 2): sessions per second with 1 and
more workers, on different tiles and on the same tiles, and whether the final map is the one
the serial order gives.

Drives are simulated without rendering over one world (``hdmap sim``'s default town), as
``scripts/bench_apply.py`` does, and perceived once with the simulator's oracle. For "other
tiles" the perceived sessions and the surveyed map are copied into as many areas as the
largest ``--workers``, each moved north by 0.05 degrees (5.5 km: separate advisory-lock tiles
and separate closures), ids prefixed per area (``hdmap.lab.bench.workers``). Each worker is a
process of its own (as a Celery ``mapping`` worker's pool child is) that opens the store and
applies sessions with ``hdmap.pipeline.run.map_perceived``, the function the ``mapping``
task runs; the clock starts when every worker has loaded the sessions and warmed up:

* ``other tiles``: W workers, worker i applies area i's sessions in recording order; the
  baseline is one worker applying the same W areas' sessions one after another;
* ``same tiles``: W workers take the sessions of one area from one queue in recording order,
  so their applies contend for the same tile locks (``pg_advisory_xact_lock``,
  ``hdmap.store.postgis_tx``) and may commit out of order; the baseline is one worker.

Printed: sessions per second, the ratio to one worker, the seconds the applies took (summed
over the workers: lock waits are inside), and whether the final map equals the serial one
object for object with every session applied exactly once (one revision each).

Usage: python scripts/bench_mapping_workers.py [--sessions N] [--duration S] [--workers 2 ...]
       [--postgis ADMIN_URL] [--seed N] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
from contextlib import ExitStack
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_apply import fresh_store, perceived, say, work_dir  # a sibling script
from hdmap.lab.bench.workers import (
    moved_session,
    moved_survey,
    run,
    save_sessions,
    state,
)
from hdmap.lab.sim.truth import map_objects

ADMIN = "postgresql://postgres@127.0.0.1:5432/postgres"


def store_url(store: Any) -> str:
    return str(store.engine.url.render_as_string(hide_password=False))


def row(tiles: str, w: int, sessions: int, one: dict[str, Any], many: dict[str, Any],
        ref: dict[str, Any], got: dict[str, Any]) -> dict[str, Any]:
    ids = [sid for sid, applied, _ in many["applied"] if applied]
    return {"tiles": tiles, "workers": w, "sessions": sessions,
            "serial_sessions_per_s": round(sessions / one["wall_s"], 3),
            "sessions_per_s": round(sessions / many["wall_s"], 3),
            "ratio": round(one["wall_s"] / many["wall_s"], 3),
            "apply_s_sum": round(sum(t for _, _, t in many["applied"]), 2),
            "wall_s": round(many["wall_s"], 2),
            "same_map": ref["objects"] == got["objects"],
            "each_once": sorted(ids) == got["revisions"] == ref["revisions"]
            and len(set(ids)) == len(ids) == sessions}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sessions", type=int, default=8, help="sessions per area")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--workers", type=int, nargs="+", default=[2])
    ap.add_argument("--seed", type=int, default=97)
    ap.add_argument("--postgis", metavar="ADMIN_URL", default=ADMIN)
    ap.add_argument("--work", type=Path, default=None)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()

    tmp, a.work = work_dir(a.work, "hdmap-bench-workers-")
    base = perceived(a.work, a.sessions, a.duration, a.seed, say)
    survey = map_objects(a.work / "sim" / "truth" / "hdmap_before.geojson")
    areas = {k: [moved_session(p, k) for p in base] for k in range(max(a.workers))}
    saved = save_sessions(a.work / "sessions.pickle", areas, survey)
    n = len(base)

    def applied(name: str, n_areas: int, plan: list[list[tuple[int, int]]],
                per_queue: int = 1) -> tuple[dict[str, Any], dict[str, Any]]:
        with ExitStack() as stack:
            store = stack.enter_context(fresh_store(a.work, name, a.postgis))
            for k in range(n_areas):
                store.import_objects(moved_survey(survey, k))
            timing = run(store_url(store), saved, plan, per_queue)
            return timing, state(store)

    rows: list[dict[str, Any]] = []
    for w in a.workers:
        say(f"other tiles: 1 worker, {w} areas x {n} sessions")
        one, ref = applied(f"serial{w}", w, [[(k, i) for k in range(w) for i in range(n)]])
        say(f"other tiles: {w} workers, one area each")
        many, got = applied(f"other{w}", w, [[(k, i) for i in range(n)] for k in range(w)])
        rows.append(row("other tiles", w, w * n, one, many, ref, got))
        say(f"same tiles: 1 worker, then {w} workers on one queue of {n} sessions")
        one, ref = applied(f"same-serial{w}", 1, [[(0, i) for i in range(n)]])
        many, got = applied(f"same{w}", 1, [[(0, i) for i in range(n)]], per_queue=w)
        rows.append(row("same tiles", w, n, one, many, ref, got))
    out = {"rows": rows, "setup": {"sessions_per_area": n, "duration_s": a.duration,
                                   "seed": a.seed, "store": "postgis"}}
    if tmp is not None:
        tmp.cleanup()
    if a.json:
        print(json.dumps(out, indent=1))
        return
    head = ["tiles", "workers", "sessions", "1 worker sessions/s", "W workers sessions/s",
            "ratio", "apply s (sum)", "wall s", "same map", "each once"]
    print("| " + " | ".join(head) + " |")
    print("|" + " --- |" * len(head))
    for r in rows:
        print("| " + " | ".join(str(r[k]) for k in (
            "tiles", "workers", "sessions", "serial_sessions_per_s", "sessions_per_s", "ratio",
            "apply_s_sum", "wall_s", "same_map", "each_once")) + " |")


if __name__ == "__main__":
    main()
