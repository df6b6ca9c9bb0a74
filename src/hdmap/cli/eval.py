"""``hdmap eval models``."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

console = Console()
DEFAULT_REAL = Path("tests/data/real_images")  # the repository's set, from its root
eval_app = typer.Typer(help="Evaluate models.", no_args_is_help=True)


@eval_app.command("models")
def eval_models(
        models: Annotated[Path | None, typer.Option(help="directory of model folders")] = None,
        data: Annotated[Path | None, typer.Option(
            help="a held-out split written by hdmap sim (rendered); default: simulate one")] =
        None,
        real: Annotated[list[Path] | None, typer.Option(
            help="a real-image set (index.csv) or a folder of real negatives; repeatable; "
                 "default: tests/data/real_images when present")] = None,
        threads: Annotated[int, typer.Option(help="onnxruntime threads")] = 2,
        as_json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
) -> None:
    """Detector AP, depth AbsRel/RMSE, ground-plane ranging and latency on held-out
    simulator frames, beside the paper's figures."""
    from hdmap.perception.evaluate import PAPER, evaluate
    from hdmap.perception.onnx import models_dir

    mdir = models or models_dir()
    real_sets = list(real) if real else [p for p in (DEFAULT_REAL,) if (p / "index.csv").exists()]
    if data is None:
        from hdmap.lab.sim.session import SimOptions
        from hdmap.lab.sim.world import WorldSpec
        from hdmap.lab.sim.write import simulate

        with tempfile.TemporaryDirectory(prefix="hdmap-eval-") as tmp:
            # a world and drives the reference models never saw (they train on seeds 11 and 23)
            simulate(Path(tmp), SimOptions(sessions=2, seed=97, fps=10.0, duration_s=30.0,
                                           train_every=3), WorldSpec(seed=97))
            out = evaluate(mdir, Path(tmp), threads, real_sets)
    else:
        out = evaluate(mdir, data, threads, real_sets)
    if as_json:
        typer.echo(json.dumps(out))
        return
    t = Table(title=f"models in {mdir} on {out['frames']} held-out simulator frames")
    for c in ("figure", "ours", f"paper ({PAPER['hardware']})"):
        t.add_column(c)
    det, dep, rng = out.get("detector", {}), out.get("depth", {}), out.get("ranging", {})
    t.add_row("detector AP@[.5:.95]", str(det.get("ap_50_95")), str(PAPER["detector_ap"]))
    t.add_row("detector AP@0.5", str(det.get("ap_50")), "-")
    t.add_row("detector ms/frame", str(det.get("latency_ms_median")), str(PAPER["detector_ms"]))
    t.add_row("depth AbsRel", str(dep.get("absrel")), str(PAPER["depth_absrel"]))
    t.add_row("depth RMSE m", str(dep.get("rmse_m")), "-")
    t.add_row("depth ms/frame", str(dep.get("latency_ms_median")), str(PAPER["depth_ms"]))
    t.add_row("ranging AbsRel: learned", str(rng.get("learned_absrel_median")), "-")
    t.add_row("ranging AbsRel: ground plane", str(rng.get("ground_plane_absrel_median")), "-")
    console.print(t)
    for r in out.get("real", []):
        rt = Table(title=f"real photos in {r['set']}: false boxes of absent classes at "
                         f"confidence {r['conf']}")
        for c in ("split", "images", "negatives", "false / negative", "max", "by class",
                  "AP@[.5:.95] positives"):
            rt.add_column(c)
        for split in ("train", "eval"):
            if split in r:
                s = r[split]
                rt.add_row(split, str(s["images"]), str(s["negatives"]),
                           str(s["false_per_negative"]), str(s["false_max_negative"]),
                           ", ".join(f"{k} {v}" for k, v in  # the three commonest (--json: all)
                                     list(s["false_by_class_negatives"].items())[:3]),
                           str(s.get("ap", {}).get("ap_50_95", "-")))
        console.print(rt)
        _print_per_class(r, "the bundled detectors together")
    for name, sets in out.get("real_by_model", {}).items():
        for r in sets:
            _print_per_class(r, f"{name} alone")
    if out.get("serving"):
        console.print("serving: " + "; ".join(f"{c}: {', '.join(m)}"
                                              for c, m in out["serving"].items()))


def _print_per_class(r: dict[str, Any], who: str) -> None:
    """Per class of the labelled real photos: boxes, recall at the serving confidence, AP@0.5."""
    rows = [(split, c, v) for split in ("train", "eval")
            for c, v in (r.get(split) or {}).get("per_class", {}).items()]
    if not rows:
        return
    t = Table(title=f"{who} on the labelled photos of {r['set']} (IoU 0.5, confidence "
                    f"{r['conf']})")
    for c in ("split", "class", "boxes", "recall", "AP@0.5"):
        t.add_column(c)
    for split, c, v in rows:
        t.add_row(split, c, str(v["boxes"]), str(v["recall"]), str(v["ap_50"]))
    console.print(t)


def register(app: typer.Typer) -> None:
    app.add_typer(eval_app, name="eval")
