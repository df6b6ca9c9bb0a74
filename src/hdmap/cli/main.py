"""The ``hdmap`` command."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from hdmap.bundle.inspect import stream_stats
from hdmap.bundle.open import ReadOptions, load_session
from hdmap.bundle.validate import validate as validate_bundle
from hdmap.cli.demo import register as register_demo
from hdmap.cli.eval import register as register_eval
from hdmap.cli.import_ import register as register_import
from hdmap.cli.map import register as register_map
from hdmap.cli.models import register as register_models
from hdmap.cli.service import register as register_service
from hdmap.cli.sim import register as register_sim
from hdmap.cli.viewer import register as register_viewer
from hdmap.config import load_settings
from hdmap.errors import BundleError

app = typer.Typer(help="hdmap: keep an HD road map up to date from phone recordings.",
                  no_args_is_help=True, add_completion=False)
console = Console()
err_console = Console(stderr=True)

PathArg = Annotated[Path, typer.Argument(help="bundle directory or .zip, GnssLogger .txt, or "
                                              "Sensor Logger export folder")]
JsonOpt = Annotated[bool, typer.Option("--json", help="print one JSON object")]


def read_options() -> ReadOptions:
    """Reader options from the settings (``HDMAP_*`` environment variables)."""
    from hdmap.service.options import read_options as from_settings

    return from_settings(load_settings())


@app.command()
def inspect(path: PathArg, as_json: JsonOpt = False) -> None:
    """List the streams of a bundle or sensor log: rows, skipped rows, time span."""
    try:
        session = load_session(path, read_options())
    except BundleError as exc:
        _fail(exc, as_json)
    stats = stream_stats(session)
    if as_json:
        typer.echo(json.dumps(stats, indent=2))
        return
    table = Table(title=f"{path} ({session.source})")
    for col in ("stream", "rows", "skipped", "start (UTC ns)", "end (UTC ns)", "providers"):
        table.add_column(col)
    for name, s in stats["streams"].items():
        providers = ", ".join(f"{k}={v}" for k, v in s.get("providers", {}).items())
        table.add_row(name, str(s["rows"]), str(s["skipped"]), str(s["t_start_ns"]),
                      str(s["t_end_ns"]), providers)
    console.print(table)


@app.command()
def validate(path: PathArg, as_json: JsonOpt = False) -> None:
    """Check a bundle against format v1. Exit 0 with a summary, or 1 listing every problem."""
    report, _ = validate_bundle(path, read_options())
    if as_json:
        typer.echo(json.dumps(report.to_dict(), indent=2))
    else:
        _print_report(report.summary, report.problems, report.ok)
    raise typer.Exit(0 if report.ok else 1)


@app.command()
def poses(path: PathArg, limit: Annotated[int, typer.Option(help="frames to print")] = 10,
          as_json: JsonOpt = False) -> None:
    """Time-align GNSS and attitude to each frame: camera position and heading per frame,
    as the pipeline computes them (levelled unless HDMAP_LEVEL_ATTITUDE=false)."""
    import numpy as np

    from hdmap.bundle.validate import read_session
    from hdmap.pipeline.run import session_poses
    from hdmap.service.options import pipeline_options

    pipe = pipeline_options(load_settings())  # the poses the pipeline uses: levelled too
    try:
        session = read_session(path, pipe.read)
        fp = session_poses(session, pipe)
    except BundleError as exc:
        _fail(exc, as_json)
    except ValueError as exc:
        err_console.print(f"[red]error[/red] {exc}")
        raise typer.Exit(1) from exc
    fwd = fp.ned_from_camera[:, :, 2]  # optical axis in NED
    heading = (np.degrees(np.arctan2(fwd[:, 1], fwd[:, 0])) + 360.0) % 360.0
    pitch = np.degrees(np.arcsin(np.clip(-fwd[:, 2], -1, 1)))
    rows = [{"t_ns": int(fp.t_ns[i]), "lat_deg": float(fp.position_llh[i, 0]),
             "lon_deg": float(fp.position_llh[i, 1]), "height_m": float(fp.position_llh[i, 2]),
             "heading_deg": float(heading[i]), "pitch_deg": float(pitch[i]),
             "usable": bool(fp.usable[i]), "reason": str(fp.reason[i])}
            for i in range(min(limit, len(fp.t_ns)))]
    if as_json:
        typer.echo(json.dumps({"declination_deg": fp.declination_deg,
                               "usable": int(fp.usable.sum()), "frames": len(fp.t_ns),
                               "poses": rows}, indent=2))
        return
    table = Table(title=f"frame poses: {int(fp.usable.sum())}/{len(fp.t_ns)} usable, "
                        f"declination {fp.declination_deg:+.2f} deg")
    for col in ("t_ns", "lat", "lon", "h (m)", "heading", "pitch", "usable"):
        table.add_column(col)
    for r in rows:
        table.add_row(str(r["t_ns"]), f"{r['lat_deg']:.7f}", f"{r['lon_deg']:.7f}",
                      f"{r['height_m']:.2f}", f"{r['heading_deg']:.1f}", f"{r['pitch_deg']:.1f}",
                      "yes" if r["usable"] else f"no ({r['reason']})")
    console.print(table)


def _print_report(summary: dict[str, Any], problems: list[Any], ok: bool) -> None:
    if summary:
        table = Table(title="summary", show_header=False)
        for k, v in summary.items():
            table.add_row(k, str(v))
        console.print(table)
    for p in problems:
        style = "red" if p.severity == "error" else "yellow"
        console.print(f"[{style}]{p.severity}[/{style}] {escape(str(p))}", highlight=False,
                      soft_wrap=True)
    n_err = sum(p.severity == "error" for p in problems)
    console.print("[green]valid[/green]" if ok else f"[red]invalid: {n_err} error(s)[/red]")


def _fail(exc: BundleError, as_json: bool) -> Any:
    if as_json:
        typer.echo(json.dumps({"ok": False, "problems": [p.to_dict() for p in exc.problems]}))
    else:
        for p in exc.problems:
            err_console.print(f"[red]error[/red] {escape(str(p))}", highlight=False, soft_wrap=True)
    raise typer.Exit(1)


# each command group is a module of hdmap.cli with a register(app), imported above and
# registered here (the order is the order of `hdmap --help`)
register_sim(app)
register_service(app)
register_demo(app)
register_map(app)
register_eval(app)
register_models(app)
register_viewer(app)
register_import(app)


def main() -> None:  # pragma: no cover - console entry
    app()
