"""``hdmap sim``, ``hdmap process`` and ``hdmap bench accuracy``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
)
from rich.table import Table

from hdmap.cli.service import DataDir

console = Console()
bench_app = typer.Typer(help="Benchmarks that print figures.", no_args_is_help=True)


def _progress() -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), console=Console(stderr=True), transient=False)


def sim(out: Annotated[Path, typer.Option("--out", help="output directory (created)")],
        sessions: Annotated[int, typer.Option(help="drives to simulate")] = 3,
        seed: Annotated[int, typer.Option(help="seed: same seed, same bytes")] = 0,
        fps: Annotated[float, typer.Option(help="camera frames per second")] = 30.0,
        duration: Annotated[float, typer.Option(help="seconds per drive")] = 120.0,
        width: Annotated[int, typer.Option(help="image width (px)")] = 640,
        height: Annotated[int, typer.Option(help="image height (px)")] = 360,
        no_render: Annotated[bool, typer.Option(
            "--no-render", help="skip the rasteriser: placeholder frames, for oracle "
                                "perception")] = False,
        train_every: Annotated[int, typer.Option(
            help="export every N-th rendered frame to DIR/train (0: none)")] = 15,
        style: Annotated[str, typer.Option(
            help="plain (flat-shaded boxes, smooth sky) or varied (clouds, windows, paving, "
                 "vegetation, pedestrians, exposure: training data that looks less clean)")]
        = "plain") -> None:
    """Simulate drives through downtown Calgary: bundles, ground truth and a training set."""
    from hdmap.lab.sim.render import STYLES
    from hdmap.lab.sim.session import SimOptions
    from hdmap.lab.sim.world import WorldSpec
    from hdmap.lab.sim.write import simulate

    if style not in STYLES:
        console.print(f"[red]error[/red] --style {style!r}: one of {', '.join(STYLES)}")
        raise typer.Exit(2)
    if out.exists() and any(out.iterdir()):
        console.print(f"[red]error[/red] {out} is not empty; choose a new directory")
        raise typer.Exit(1)
    opts = SimOptions(sessions=sessions, seed=seed, fps=fps, duration_s=duration, width=width,
                      height=height, render=not no_render, train_every=train_every,
                      style=style)
    with _progress() as bar:
        tasks: dict[str, TaskID] = {}

        def step(sid: str, done: int, total: int) -> None:
            if sid not in tasks:
                tasks[sid] = bar.add_task(f"session {sid[:8]}", total=total)
            bar.update(tasks[sid], completed=done)

        result = simulate(out, opts, WorldSpec(seed=seed), step)
    console.print(f"{len(result.sessions)} bundles in {out / 'bundles'}, truth in "
                  f"{out / 'truth'}" + ("" if no_render else f", training set in {out / 'train'}"))


def process(paths: Annotated[list[Path], typer.Argument(
                help="bundle directories or zips (with --map), or one directory written by "
                     "hdmap sim")],
            map_url: Annotated[str | None, typer.Option(
                "--map", envvar="HDMAP_MAP_URL", help="the map: a SQLite file or a "
                "postgresql:// URL (real bundles go here)")] = None,
            dry_run: Annotated[bool, typer.Option(
                "--dry-run", help="show what would change; write nothing")] = False,
            as_json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
            perception: Annotated[str | None, typer.Option(
                help="oracle (a simulation's truth) or onnx (the models); default: oracle for "
                     "a simulation, onnx for bundles")] = None,
            models: Annotated[Path | None, typer.Option(help="model folders for onnx")] = None,
            fov_deg: Annotated[float | None, typer.Option(
                "--fov-deg", min=1.0, max=179.0, help="a recording's horizontal field of "
                "view where it gives no focal length (CAMM, BlackVue, a video + GPX), as "
                "hdmap import")] = None,
            evidence: Annotated[bool, typer.Option(
                "--evidence", help="keep the evidence images (crops, views) in the service's "
                "blob store, as the workers do: HDMAP_DATA_DIR's blobs (--data-dir) or S3 "
                "(HDMAP_S3_*), where 'hdmap serve' shows them; off by default")] = False,
            data_dir: DataDir = None,
            ) -> None:
    """Process bundles against a map (``--map``: SQLite or PostGIS; the same application
    layer as the workers; ``--dry-run`` writes nothing), or run the pipeline over a
    simulation's bundles against its HD map held in memory and score the diff."""
    from hdmap.cli.service import process_bundles

    sim = len(paths) == 1 and (paths[0] / "truth").is_dir() and (paths[0] / "bundles").is_dir()
    if map_url is not None or not sim:
        process_bundles(paths, map_url, dry_run, as_json, perception or "onnx", models,
                        fov_deg, evidence=evidence, data_dir=data_dir)
        return
    sim_dir = paths[0]
    perception = perception or "oracle"
    from hdmap.lab.bench.accuracy import score
    from hdmap.lab.sim.oracle import OraclePerception
    from hdmap.lab.sim.truth import load_cameras, load_world, map_objects
    from hdmap.perception.onnx import load_models
    from hdmap.pipeline.run import process_bundle
    from hdmap.store.memory import MemoryMapStore

    world = load_world(sim_dir)
    port = OraclePerception(world, load_cameras(sim_dir)) if perception == "oracle" else \
        load_models(models)
    store = MemoryMapStore(map_objects(sim_dir / "truth" / "hdmap_before.geojson"))
    bundles = sorted((sim_dir / "bundles").iterdir(),
                     key=lambda p: (json.loads((p / "manifest.json").read_text())[
                         "start_time_utc"], p.name))
    results = []
    with _progress() as bar:
        task = bar.add_task("sessions", total=len(bundles))
        for b in bundles:
            results.append(process_bundle(b, port, store))
            bar.advance(task)
    summary = {"sessions": [{"session_id": r.session_id, "applied": r.applied, "adds": r.adds,
                             "deletes": r.deletes, "keeps": len(r.keeps), **r.counts,
                             "timings_s": r.timings_s} for r in results],
               "score": score(world, store.all_objects(), results, 2.0)}
    if as_json:
        typer.echo(json.dumps(summary, indent=2))
        return
    table = Table(title=f"pipeline over {sim_dir}")
    for col in ("session", "keyframes", "detections", "observations", "adds", "deletes", "keeps"):
        table.add_column(col)
    for r in results:
        table.add_row(r.session_id[:8], str(r.counts["keyframes"]), str(r.counts["detections"]),
                      str(r.counts["observations"]), str(len(r.adds)), str(len(r.deletes)),
                      str(len(r.keeps)))
    console.print(table)
    console.print(summary["score"])


@bench_app.command("accuracy")
def bench_accuracy(
        as_json: Annotated[bool, typer.Option("--json", help="print {\"rows\": [...]}")] = False,
        k: Annotated[list[int] | None, typer.Option("--k", help="session counts (repeat)")] = None,
        duration: Annotated[float, typer.Option(help="seconds per drive")] = 180.0,
        seed: Annotated[int | None, typer.Option(
            help="world and drives seed (default 0; with --perception onnx 97, a world the "
                 "models never trained on: they trained on 11 and 23)")] = None,
        no_align: Annotated[bool, typer.Option("--no-align", help="skip the map-aided "
                                                                  "correction")] = False,
        no_level: Annotated[bool, typer.Option("--no-level", help="take the phone's attitude "
                                               "as reported (no accelerometer levelling, no "
                                               "gyro-aided smoothing)")] = False,
        no_upright: Annotated[bool, typer.Option("--no-upright", help="onnx: detect rolled "
                                                 "frames as they are (not turned level)")
                              ] = False,
        rule: Annotated[list[str] | None, typer.Option(
            "--rule", help="delete rules (repeat): visible, region, evidence")] = None,
        perception: Annotated[str, typer.Option(
            help="oracle (from the truth) or onnx (rendered frames through the models)")] =
        "oracle",
        models: Annotated[Path | None, typer.Option(help="model folders for onnx")] = None,
        fps: Annotated[float | None, typer.Option(
            help="frames per second (default 30; 10 with onnx: rendering is the cost)")] = None,
        scenario: Annotated[str, typer.Option(
            help="default, night-rain, canyon (15-25 m GNSS multipath jumps), crooked-mount "
                 "(every 4th phone turned 6-12 deg), clock-offset (every 4th camera clock "
                 "off by 200-400 ms)")] = "default",
        degraded: Annotated[str, typer.Option(
            help="bad sessions mixed in: none, blind-N (N of the drives see nothing; N = 1, "
                 "2, 3, 5), half-blind-N (N keep a fifth of their detections; 1, 2), "
                 "shifted-1 (one drive's positions 15 m off), absent-N (the drives blind-N "
                 "spoils left out: what the good ones alone find)")] = "none",
        work: Annotated[Path | None, typer.Option(
            help="keep the simulated drives here and reuse them when the options match "
                 "(default: a temporary directory)")] = None,
        ) -> None:
    """Map-update accuracy on simulated drives with oracle perception: ADD / DELETE
    precision and recall, KEEP accuracy, position errors, for each delete rule; and how many
    sessions each change needed before it was found (k = 1 .. the largest K)."""
    from hdmap.lab.bench.accuracy import SCENARIOS, AccuracyOptions, run

    if scenario not in SCENARIOS:
        raise typer.BadParameter(f"one of {', '.join(SCENARIOS)}", param_hint="--scenario")
    from hdmap.lab.bench.degraded import DEGRADED

    if degraded != "none" and degraded not in DEGRADED:
        raise typer.BadParameter(f"none or one of {', '.join(DEGRADED)}",
                                 param_hint="--degraded")
    onnx = perception == "onnx"
    opts = AccuracyOptions(ks=tuple(sorted(set(k or [1, 3, 10]))),
                           seed=seed if seed is not None else (97 if onnx else 0),
                           duration_s=duration, align=not no_align, level=not no_level,
                           upright=not no_upright,
                           rules=tuple(rule or ("visible", "region", "evidence")),
                           perception=perception, models=models,
                           fps=fps if fps is not None else (10.0 if onnx else 30.0),
                           scenario=scenario, degraded=degraded)
    err = Console(stderr=True)
    if work is not None:
        work.mkdir(parents=True, exist_ok=True)
    out = run(opts, work, progress=lambda msg: err.print(f"[dim]{msg}[/dim]"))
    if as_json:
        typer.echo(json.dumps(out))
        return
    cols = {"k": "K", "delete_rule": "rule", "add_precision": "add P", "add_recall": "add R",
            "delete_precision": "del P", "delete_recall": "del R", "keep_accuracy": "keep",
            "add_pos_err_median_m": "add err p50 m", "add_pos_err_p95_m": "add err p95 m",
            "obs_pos_err_median_m": "obs err p50 m"}
    table = Table(title=f"map-update accuracy ({perception} perception, urban-canyon GNSS, "
                        f"seed {opts.seed}, scenario {scenario})")
    for label in cols.values():
        table.add_column(label)
    for r in out["rows"]:
        table.add_row(*("-" if r[c] is None else str(r[c]) for c in cols))
    console.print(table)
    setup = out["setup"]
    curve = Table(title=f"changes found after k sessions (of {setup['added']} added, "
                        f"{setup['removed']} removed): adds / deletes (false deletes)")
    curve.add_column("k")
    for name in opts.rules:
        curve.add_column(name)
    by = {(c["k"], c["delete_rule"]): c for c in out["curve"]}
    for kk in sorted({c["k"] for c in out["curve"]}):
        curve.add_row(str(kk), *(f"{by[kk, n]['adds_found']} / {by[kk, n]['deletes_found']} "
                                 f"({by[kk, n]['false_deletes']})" for n in opts.rules))
    console.print(curve)
    if "lost_counts" in out:
        lost = Table(title=f"missed changes at K = {max(opts.ks)} by the stage that lost them")
        lost.add_column("rule")
        lost.add_column("adds lost: not enough sessions / not detected / badly ranged / "
                        "not matched")
        lost.add_column("deletes lost: not enough sessions / matched in error")
        for name, c in out["lost_counts"].items():
            lost.add_row(name, " / ".join(str(v) for v in c["add"].values()),
                         " / ".join(str(v) for v in c["delete"].values()))
        console.print(lost)


def register(app: typer.Typer) -> None:
    app.command()(sim)
    app.command()(process)
    app.add_typer(bench_app, name="bench")
