"""``hdmap demo``: the whole service on the embedded default, on simulated drives."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

console = Console()


def demo(out: Annotated[Path, typer.Option(help="where everything goes (created)")] =
         Path("demo-out"),
         sessions: Annotated[int, typer.Option(help="drives to simulate and upload")] = 6,
         seed: Annotated[int, typer.Option(help="world and drives")] = 1,
         perception: Annotated[str, typer.Option(
             help="models (the bundled ONNX models on rendered frames) or oracle (the "
                  "simulator's truth: seconds, no rendering)")] = "models",
         duration: Annotated[float, typer.Option(help="seconds per drive")] = 45.0,
         fps: Annotated[float, typer.Option(help="camera frames per second")] = 3.0,
         delete_rule: Annotated[str, typer.Option(
             help="evidence (the demo's: six drives are few), visible (the service's "
                  "default) or region (the paper's)")] = "evidence",
         models: Annotated[Path | None, typer.Option(
             help="a folder of model folders (hdmap-det-s, hdmap-depth-s) to use instead of "
                  "the bundled ones (the service's HDMAP_MODELS_DIR)")] = None,
         as_json: Annotated[bool, typer.Option("--json", help="print the report")] = False,
         ) -> None:
    """Start the service (API and workers, embedded), import a simulated HD map, simulate
    drives past planted changes, upload them through the API, follow the jobs, read the
    changes back and score them; writes DIR/report.json, DIR/*.png and DIR/viewer.html."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from hdmap.lab.demo import DemoOptions, run_demo

    if perception not in ("models", "oracle"):
        console.print("[red]error[/red] --perception is models or oracle")
        raise typer.Exit(2)
    if models is not None and not models.is_dir():
        console.print(f"[red]error[/red] --models {models}: not a folder")
        raise typer.Exit(2)
    opts = DemoOptions(out=out, sessions=sessions, seed=seed, perception=perception,
                       duration_s=duration, fps=fps, delete_rule=delete_rule,
                       models=models.resolve() if models is not None else None)
    err = Console(stderr=True)
    with Progress(TextColumn("{task.description:<28}"), BarColumn(), TextColumn(
            "{task.completed:>3.0f}/{task.total:.0f}"), TimeElapsedColumn(), console=err,
            disable=as_json) as bar:
        try:
            report = run_demo(opts, lambda m: bar.console.print(m), bar)
        except (FileExistsError, TimeoutError, RuntimeError) as exc:
            err.print(f"[red]error[/red] {exc}")
            raise typer.Exit(1) from exc
    if as_json:
        typer.echo(json.dumps(report, indent=2))
        return
    print_report(report, out)


def print_report(r: dict[str, Any], out: Path) -> None:
    s = r["scores"]

    def f(v: Any) -> str:
        return "-" if v is None else f"{v:.2f}" if isinstance(v, float) else str(v)

    t = Table(title="changes found against the planted ones", width=78)
    for c in ("change", "planted", "found", "precision", "recall", "median err m"):
        t.add_column(c, justify="right" if c != "change" else "left")
    t.add_row("add", str(r["planted"]["adds"]), str(r["found"]["adds"]),
              f(s["add_precision"]), f(s["add_recall"]), f(s["add_pos_err_median_m"]))
    t.add_row("delete", str(r["planted"]["deletes"]), str(r["found"]["deletes"]),
              f(s["delete_precision"]), f(s["delete_recall"]), "-")
    t.add_row("keep (unchanged)", "-", "-", "-", f(s["keep_accuracy"]), "-")
    console.print(t)
    st = Table(title=f"time per stage, {r['jobs']['total']} jobs", width=78)
    st.add_column("stage")
    st.add_column("seconds", justify="right")
    st.add_column("share", justify="right")
    total = sum(r["stage_seconds"].values()) or 1.0
    for k, v in r["stage_seconds"].items():
        st.add_row(k, f"{v:.1f}", f"{100 * v / total:.0f} %")
    console.print(st)
    console.print(f"real-time factor {r['real_time_factor']} (processing {r['processing_s']:.0f}"
                  f" s for {r['recording_s']:.0f} s recorded); jobs {r['jobs']['succeeded']}/"
                  f"{r['jobs']['total']} succeeded; wall {r['wall_s']:.0f} s")
    console.print(f"report: {out / 'report.json'}; plots: "
                  f"{', '.join(str(out / p) for p in r.get('plots', []))}; viewer: "
                  f"{out / 'viewer.html'}")


def register(app: typer.Typer) -> None:
    app.command()(demo)
