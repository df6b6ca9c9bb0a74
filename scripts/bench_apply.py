"""What a store's ``apply`` costs as sessions pile up in one place, per delete rule.

Every apply re-derives the closure of the session's region from the surveyed objects and all
evidence touching it (``hdmap.store.apply``). With the ``evidence`` rule that replay runs
twice: once with the existence model's constants, to fit the model to the passes of the
objects it kept (``hdmap.mapping.detection_fit``), and once more with the fitted model.
This script measures that cost side by side, in one run, on the same perceived sessions:

* ``visible``: the count rule (one replay);
* ``evidence-constants``: the evidence rule without the fit (``fit_min_trials = 0``, one
  replay);
* ``evidence``: the default (the fit, so two replays).

Drives are simulated without rendering over one world (``hdmap sim``'s default town) and
perceived once with the simulator's oracle; each variant then applies them in recording
order to its own fresh store (SQLite by default, PostGIS with ``--postgis``), timing
``map_perceived`` (fetch, align, apply). Printed: the apply time at chosen k, the total, the
ratio of each variant to ``visible``, and the final map scored against the simulator's truth
as ``hdmap bench accuracy`` scores it (changes found, false adds, false deletes).

* ``incremental``: the evidence rule applied incrementally (``apply_mode="incremental"``,
  ``hdmap.store.incremental``): the model frozen at the first apply, each later session
  stepping the stored state; after the run its map is compared object for object with a
  replay from scratch of the stored sessions with that model ("differences from replay").

Also printed: p50 / p95 of the applies over the run, around the 100th and over the last
``2 W`` (``--window W``), and their growth (the last p50 over the 100th's). ``--total N``
applies N sessions: the simulated drives and then the same drives again under new ids and
later times (simulating a thousand drives takes hours on a small machine).

Usage: python scripts/bench_apply.py [--sessions N] [--total N] [--duration S] [--seed N]
       [--variants NAME ...] [--postgis ADMIN_URL] [--work DIR] [--window W] [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pickle
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import theilslopes

from hdmap.bundle.validate import read_session
from hdmap.lab.bench.accuracy import changes_found, explain_false_adds, false_delete_ids
from hdmap.lab.sim.oracle import OraclePerception
from hdmap.lab.sim.session import SimOptions
from hdmap.lab.sim.truth import load_cameras, load_world, map_objects
from hdmap.lab.sim.world import World, WorldSpec
from hdmap.lab.sim.write import simulate
from hdmap.mapping.types import MapObject, Params
from hdmap.pipeline.run import PerceivedSession, PipelineOptions, map_perceived, perceive_session
from hdmap.store.incremental import map_differences
from hdmap.store.open import MapRepository, open_store

VARIANTS: dict[str, Params] = {
    "visible": Params(delete_rule="visible"),
    "evidence-constants": dataclasses.replace(
        Params(delete_rule="evidence"),
        existence=dataclasses.replace(Params().existence, fit_min_trials=0)),
    "evidence": Params(delete_rule="evidence"),
    # the stored state stepped (hdmap.store.incremental), the model frozen at the first apply
    "incremental": Params(delete_rule="evidence", apply_mode="incremental"),
}


def perceived(work: Path, sessions: int, duration_s: float, seed: int,
              say: Any) -> list[PerceivedSession]:
    """The sessions simulated and perceived (kept in ``work`` and reused when asked for
    again with the same figures: simulating hundreds of drives takes most of the run)."""
    kept = work / f"perceived-{sessions}-{duration_s:g}-{seed}.pickle"
    if kept.exists():
        say(f"reusing the perceived sessions in {kept}")
        with kept.open("rb") as f:
            out: list[PerceivedSession] = pickle.load(f)  # our own file
        return out
    out = _perceived(work, sessions, duration_s, seed, say)
    with kept.open("wb") as f:
        pickle.dump(out, f)
    return out


def _perceived(work: Path, sessions: int, duration_s: float, seed: int,
               say: Any) -> list[PerceivedSession]:
    say(f"simulating {sessions} drives of {duration_s:g} s (no rendering), seed {seed}")
    res = simulate(work / "sim", SimOptions(sessions=sessions, seed=seed, fps=10.0,
                                            duration_s=duration_s, render=False,
                                            train_every=0), WorldSpec(seed=seed))
    world = load_world(work / "sim")
    oracle = OraclePerception(world, load_cameras(work / "sim"), seed=seed)
    out = []
    for i, s in enumerate(sorted(res.sessions, key=lambda s: s.t0_ns), start=1):
        say(f"perceiving {i}/{sessions} (oracle)")
        out.append(perceive_session(read_session(res.bundle(s)), oracle, PipelineOptions()))
    return out


def repeated(sessions: list[PerceivedSession], total: int) -> list[PerceivedSession]:
    """``total`` sessions: the perceived drives, then the same drives again under new ids
    and later times (each round after the last one's end), in recording order: the stored
    state grows as with new drives (sessions, their lists, confidences) without simulating
    them (hundreds of drives take most of an hour here)."""
    if total <= len(sessions):
        return sessions[:total]
    span = max(int(p.key_t_ns[-1]) for p in sessions if len(p.key_t_ns)) - min(
        int(p.key_t_ns[0]) for p in sessions if len(p.key_t_ns)) + 10**9
    out = list(sessions)
    for i in range(len(sessions), total):
        p, k = sessions[i % len(sessions)], i // len(sessions)
        sid = f"{p.session_id}-r{k}"
        out.append(dataclasses.replace(
            p, session_id=sid, key_t_ns=p.key_t_ns + k * span,
            observations=[dataclasses.replace(
                o, obs_id=o.obs_id.replace(p.session_id, sid) if p.session_id in o.obs_id
                else f"{o.obs_id}-r{k}", session_id=sid, t_ns=o.t_ns + k * span)
                for o in p.observations]))
    return out


@contextmanager
def fresh_store(work: Path, name: str, postgis: str | None) -> Iterator[MapRepository]:
    if postgis is None:
        path = work / f"{name}.sqlite"
        path.unlink(missing_ok=True)
        yield open_store(f"sqlite:///{path}")
        return
    from sqlalchemy import make_url, text

    from hdmap.store.migrate import upgrade
    from hdmap.store.postgis import make_engine

    db = f"bench_apply_{uuid.uuid4().hex[:8]}"
    admin = make_engine(postgis).execution_options(isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(text(f'CREATE DATABASE "{db}"'))
    url = make_url(postgis).set(database=db).render_as_string(hide_password=False)
    try:
        upgrade(url)
        yield open_store(url)
    finally:
        with admin.connect() as c:
            c.execute(text(f'DROP DATABASE IF EXISTS "{db}" WITH (FORCE)'))
        admin.dispose()


def run_variant(store: MapRepository, survey: Path, sessions: list[PerceivedSession],
                params: Params, refit: bool = True) -> dict[str, Any]:
    store.import_objects(map_objects(survey))
    opts = PipelineOptions(params=params)
    apply_s, total_s = [], []
    for p in sessions:
        t0 = time.perf_counter()
        r = map_perceived(p, store, opts)
        total_s.append(time.perf_counter() - t0)
        apply_s.append(r.timings_s.get("apply", 0.0))
        if len(apply_s) % 100 == 0:
            print(f"applied {len(apply_s)}, the last {1000 * apply_s[-1]:.0f} ms", file=sys.stderr,
                  flush=True)
    final = store.all_objects()
    out: dict[str, Any] = {"apply_s": apply_s, "map_s": total_s, "final": final}
    if params.apply_mode == "incremental":  # the same map as a replay from scratch?
        t0 = time.perf_counter()
        out["replay_differences"] = map_differences(final, store.replayed(params))  # type: ignore[attr-defined]
        out["replay_s"] = time.perf_counter() - t0
    if params.apply_mode == "incremental" and refit:
        t0 = time.perf_counter()  # the periodic step: refit to every session, replay if moved
        fit = store.refit(params, params.refit_tolerance)  # type: ignore[attr-defined]
        out["refit"] = {"s": round(time.perf_counter() - t0, 2), "change": fit.change,
                        "replayed": fit.replayed, "final": store.all_objects()}
    return out


def percentiles_ms(apply_s: list[float], lo: int, hi: int) -> tuple[float, float]:
    """p50 and p95 (ms) of the applies number ``lo`` to ``hi`` (1-based, inclusive)."""
    win = np.array(apply_s[max(lo, 1) - 1:hi]) * 1000
    return float(np.percentile(win, 50)), float(np.percentile(win, 95))


def end_state(world: World, final: list[MapObject]) -> dict[str, int]:
    """The final map against the truth (``hdmap bench accuracy``'s scoring)."""
    found = changes_found(world, final, 2.0)
    return {"added_found": len(found & set(world.added)), "added_true": len(world.added),
            "removed_found": len(found & set(world.removed)),
            "removed_true": len(world.removed),
            "false_adds": len(explain_false_adds(world, final, 2.0)),
            "false_deletes": len(false_delete_ids(world, final))}


def windows(apply_s: list[float], half: int) -> dict[str, float]:
    """p50 / p95 of the applies around the 100th (``100 +- half``; the n/3-th with fewer
    than 300 sessions) and of the last ``2 half`` (the k-th apply's figures as sessions
    pile up), and growth = the ratio of the two p50s."""
    n = len(apply_s)
    at = min(100, max(half + 1, n // 3))  # fewer than 300 sessions: a third of the way in
    p50_100, p95_100 = percentiles_ms(apply_s, at - half, at + half)
    p50_n, p95_n = percentiles_ms(apply_s, n - 2 * half + 1, n)
    p50_all, p95_all = percentiles_ms(apply_s, 1, n)
    return {"at": at, "p50_ms": round(p50_all, 1), "p95_ms": round(p95_all, 1),
            "p50_ms_at_100": round(p50_100, 1), "p95_ms_at_100": round(p95_100, 1),
            "p50_ms_last": round(p50_n, 1), "p95_ms_last": round(p95_n, 1),
            "growth_100_to_last": round(p50_n / p50_100, 2) if p50_100 > 0 else float("nan"),
            "growth_fit": fitted_growth(apply_s, at)}


def fitted_growth(apply_s: list[float], at: int) -> float:
    """The ratio of the last apply's time to the ``at``-th's on the Theil-Sen line through
    every apply from the ``at``-th on: the same question as the windows' p50s, answered by
    all the applies between (two windows of 20 move by 10 % from run to run on this shared
    machine; the line through 900 applies does not)."""
    n = len(apply_s)
    if n - at < 10:
        return float("nan")
    k = np.arange(at, n + 1, dtype=np.float64)
    slope, intercept, _, _ = theilslopes(np.array(apply_s[at - 1:]), k)
    first = intercept + slope * at
    return round(float((intercept + slope * n) / first), 2) if first > 0 else float("nan")


def say(msg: str) -> None:
    """Progress, on stderr (stdout is the result)."""
    print(msg, file=sys.stderr, flush=True)


def work_dir(work: Path | None, prefix: str) -> tuple[Any, Path]:
    """``work`` made, or a temporary directory (returned too, to clean up) when none."""
    tmp = None
    if work is None:
        tmp = tempfile.TemporaryDirectory(prefix=prefix)
        work = Path(tmp.name)
    work.mkdir(parents=True, exist_ok=True)
    return tmp, work


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sessions", type=int, default=30)
    ap.add_argument("--total", type=int, default=None,
                    help="apply this many sessions: the simulated ones, then the same drives "
                         "again under new ids and later times")
    ap.add_argument("--no-refit", action="store_true",
                    help="incremental: no refit after the run (a refit replays every session)")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=97)
    ap.add_argument("--at", type=int, nargs="*", default=[1, 5, 10, 20, 30],
                    help="report the apply time after these many sessions")
    ap.add_argument("--postgis", metavar="ADMIN_URL", default=None,
                    help="apply to scratch PostGIS databases made through this URL "
                         "(e.g. postgresql://postgres@127.0.0.1:5432/postgres)")
    ap.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=list(VARIANTS),
                    help="which to run (the ratio needs visible)")
    ap.add_argument("--window", type=int, default=10,
                    help="p50/p95 windows: the applies 100 +- W and the last 2 W")
    ap.add_argument("--work", type=Path, default=None,
                    help="keep the simulation and the perceived sessions here (reused)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()

    tmp, a.work = work_dir(a.work, "hdmap-bench-apply-")
    sessions = perceived(a.work, a.sessions, a.duration, a.seed, say)
    if a.total is not None:
        sessions = repeated(sessions, a.total)
    survey = a.work / "sim" / "truth" / "hdmap_before.geojson"
    world = load_world(a.work / "sim")
    # one apply before timing anything, so that no variant pays the first-call costs
    warm = open_store("memory")
    warm.import_objects(map_objects(survey))
    map_perceived(sessions[0], warm, PipelineOptions(params=VARIANTS["evidence"]))
    results: dict[str, dict[str, Any]] = {}
    for name in a.variants:
        params = VARIANTS[name]
        say(f"applying {len(sessions)} sessions: {name}")
        with fresh_store(a.work, name, a.postgis) as store:
            results[name] = run_variant(store, survey, sessions, params, not a.no_refit)
    ks = sorted({k for k in a.at if 1 <= k <= len(sessions)} | {len(sessions)})
    base = sum(results["visible"]["apply_s"]) if "visible" in results else 0.0
    rows = [{"variant": name, "store": "postgis" if a.postgis else "sqlite",
             **{f"apply_ms_k{k}": round(1000 * r["apply_s"][k - 1], 1) for k in ks},
             "apply_total_s": round(sum(r["apply_s"]), 3),
             "map_total_s": round(sum(r["map_s"]), 3),
             "ratio_vs_visible": round(sum(r["apply_s"]) / base, 2) if base else None,
             **windows(r["apply_s"], a.window),
             "replay_differences": len(r["replay_differences"])
             if "replay_differences" in r else None,
             **({"refit_s": r["refit"]["s"], "refit_change": r["refit"]["change"],
                 "refit_replayed": r["refit"]["replayed"],
                 "after_refit": end_state(world, r["refit"]["final"])} if "refit" in r else {}),
             **end_state(world, r["final"])} for name, r in results.items()]
    out = {"rows": rows, "setup": {"sessions": len(sessions), "duration_s": a.duration,
                                   "seed": a.seed, "observations": sum(
                                       len(p.observations) for p in sessions)}}
    if tmp is not None:
        tmp.cleanup()
    if a.json:
        print(json.dumps(out, indent=1))
        return
    at = rows[0]["at"] if rows else 100
    head = ["variant", *[f"k={k} ms" for k in ks], "apply total s", "x visible",
            "p50 / p95 ms", f"p50 / p95 ms k={at}+-{a.window}",
            f"p50 / p95 ms last {2 * a.window}", "growth", "growth (line)",
            "differences from replay",
            "adds found", "removals found", "false adds", "false deletes"]
    print("| " + " | ".join(head) + " |")
    print("|" + " --- |" * len(head))
    for r in rows:
        cells = [r["variant"], *[f'{r[f"apply_ms_k{k}"]:.1f}' for k in ks],
                 f'{r["apply_total_s"]:.2f}',
                 "n/a" if r["ratio_vs_visible"] is None else f'{r["ratio_vs_visible"]:.2f}',
                 f'{r["p50_ms"]:.1f} / {r["p95_ms"]:.1f}',
                 f'{r["p50_ms_at_100"]:.1f} / {r["p95_ms_at_100"]:.1f}',
                 f'{r["p50_ms_last"]:.1f} / {r["p95_ms_last"]:.1f}',
                 f'{r["growth_100_to_last"]:.2f}', f'{r["growth_fit"]:.2f}',
                 "n/a" if r["replay_differences"] is None else str(r["replay_differences"]),
                 f'{r["added_found"]}/{r["added_true"]}',
                 f'{r["removed_found"]}/{r["removed_true"]}', str(r["false_adds"]),
                 str(r["false_deletes"])]
        print("| " + " | ".join(cells) + " |")
    for r in rows:
        if "refit_s" in r:
            e = r["after_refit"]
            print(f'\n{r["variant"]}: then a refit in {r["refit_s"]:.2f} s (largest parameter '
                  f'change {r["refit_change"]:.3g}, replayed: {r["refit_replayed"]}): adds found '
                  f'{e["added_found"]}/{e["added_true"]}, removals found {e["removed_found"]}/'
                  f'{e["removed_true"]}, false adds {e["false_adds"]}, false deletes '
                  f'{e["false_deletes"]}')


if __name__ == "__main__":
    main()
