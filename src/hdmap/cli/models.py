"""``hdmap models check``: validate a model folder, run it on an image, draw what it found."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, NoReturn

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

if TYPE_CHECKING:
    from hdmap.perception.manifest import ModelError

console = Console()
err_console = Console(stderr=True)
models_app = typer.Typer(help="Check detector and depth models.", no_args_is_help=True)


@models_app.command("check")
def check(
        folder: Annotated[Path, typer.Argument(help="a model folder (manifest.json + .onnx) or a "
                                                    "folder of them, e.g. models/")],
        image: Annotated[Path | None, typer.Option(
            help="a PNG or JPEG; default: a built-in simulator frame")] = None,
        out: Annotated[Path, typer.Option(help="the PNG to draw to")] = Path(
            "models-check.png"),
        conf: Annotated[float, typer.Option(help="detector confidence threshold")] = 0.3,
        threads: Annotated[int, typer.Option(help="onnxruntime threads")] = 2,
        as_json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
) -> None:
    """Validate the manifests and .onnx files (sha256, task, class map, detector layout v5 /
    v8 / e2e, depth output), run them on the image and draw the boxes (class, score) and the
    depth map beside them. Exit 1 with each problem's code when anything is wrong."""
    import cv2

    from hdmap.perception.check import check_folder, draw, read_image
    from hdmap.perception.manifest import ModelError

    try:
        if image is not None:
            img = read_image(image)
        else:  # the simulator's street (the lab), loaded only without an image
            from hdmap.lab.sim.still import synthetic_frame
            img = synthetic_frame()
    except ModelError as exc:
        _fail_image(exc, folder, image, as_json)
    report, found = check_folder(folder, img, str(image) if image else "synthetic", conf,
                                 threads)
    if report.models and (found.boxes is not None or found.depth_m is not None):
        if not cv2.imwrite(str(out), draw(img, found)):
            report.problems.append({"code": "model.out_unwritable",
                                    "message": f"cannot write {out}", "file": str(out),
                                    "hint": "give --out a writable .png path"})
        else:
            report.out = str(out)
    if as_json:
        typer.echo(json.dumps(report.to_dict(), indent=2))
    else:
        _print(report.to_dict())
    raise typer.Exit(0 if report.ok else 1)


def _fail_image(exc: ModelError, folder: Path, image: Path | None, as_json: bool) -> NoReturn:
    from hdmap.perception.check import CheckReport, problem_dict

    rep = CheckReport(str(folder), str(image), problems=[problem_dict(exc)])
    if as_json:
        typer.echo(json.dumps(rep.to_dict(), indent=2))
    else:
        _print(rep.to_dict())
    raise typer.Exit(1)


def _print(rep: dict[str, object]) -> None:
    t = Table(title=f"models in {rep['folder']} on {rep['image']}")
    for c in ("model", "task", "status", "details"):
        t.add_column(c)
    models = rep["models"]
    assert isinstance(models, list)
    for m in models:
        details = []
        for k in ("layout", "input", "classes", "found", "boxes_unmapped", "valid_fraction",
                  "depth_m_p1_p50_p99", "latency_ms"):
            if k in m:
                details.append(f"{k}={m[k]}")
        if m.get("unmapped"):
            details.append(f"unmapped (dropped): {len(m['unmapped'])}")
        t.add_row(escape(m["name"] or m["manifest"]), m["task"],
                  "[green]ok[/green]" if m["ok"] else "[red]failed[/red]",
                  escape("; ".join(details)))
    console.print(t)
    problems = list(rep["problems"]) if isinstance(rep["problems"], list) else []
    for m in models:
        problems += m["problems"]
    for p in problems:
        err_console.print(f"[red]{escape(p['code'])}[/red] {escape(p['message'])}"
                          + (f" ({escape(p['file'])})" if p.get("file") else ""))
        if p.get("hint"):
            err_console.print(f"  fix: {escape(p['hint'])}")
    if rep.get("out"):
        console.print(f"drawn to {escape(str(rep['out']))}")


def register(app: typer.Typer) -> None:
    app.add_typer(models_app, name="models")
