"""``hdmap import``: turn real recordings (geotagged photos, GoPro / CAMM / BlackVue MP4s,
a video with a GPX or NMEA track) into a bundle."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape

console = Console()
err = Console(stderr=True)


def import_command(
        sources: Annotated[list[Path], typer.Argument(
            help="a folder of geotagged JPEG photos, a GoPro MP4 (GPMF), a CAMM or a "
                 "BlackVue MP4, or a video (with --track, or clip.gpx / clip.nmea beside it)")],
        out: Annotated[Path, typer.Option("--out", help="the bundle folder to write (new)")],
        fov_deg: Annotated[float | None, typer.Option(
            "--fov-deg", min=1.0, max=179.0,
            help="horizontal field of view, when the source gives no focal length")] = None,
        track: Annotated[Path | None, typer.Option(
            "--track", help="the video's GPX or NMEA track (default: clip.gpx / clip.nmea "
                            "beside clip.mp4)")] = None,
        clock_offset_s: Annotated[float | None, typer.Option(
            "--clock-offset-s", min=-3_155_760_000, max=3_155_760_000,  # = MAX_CLOCK_OFFSET_S
            help="seconds to add to the video's creation time (mvhd) to get UTC, e.g. -7200 "
                 "for a camera clock on UTC+2, at most 100 years either way (no creation "
                 "time: to the track's first fix); default: "
                 "estimated from the overlap")] = None,
        refine_offset: Annotated[bool, typer.Option(
            "--refine-offset", help="refine the video's start by the track's speed against "
                                    "the video's optical flow (decodes 5 frame pairs a "
                                    "second; needs a drive whose speed changes)")] = False,
        as_json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
) -> None:
    """Convert a recording into a bundle (format v1), validated, all or nothing; what the
    recording lacked is estimated and listed as import.* warnings."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from hdmap.bundle.importers import ImportOptions, detect, read_recording, work_items
    from hdmap.bundle.importers.emit import emit
    from hdmap.cli.main import _fail, _print_report, read_options
    from hdmap.errors import BundleError

    opts = ImportOptions(fov_deg=fov_deg, track=track, clock_offset_s=clock_offset_s,
                         refine_offset=refine_offset)
    try:
        kind = detect(sources, opts)
        with Progress(TextColumn("{task.description:<24}"), BarColumn(), MofNCompleteColumn(),
                      console=err, disable=as_json) as bar:
            task = bar.add_task(f"reading {kind}", total=work_items(kind, sources))
            rec = read_recording(kind, sources, opts, lambda n: bar.advance(task, n))
            bar.add_task("writing and validating", total=None)
            report = emit(rec, out, read_options())
    except BundleError as exc:
        _fail(exc, as_json)
    except OSError as exc:
        err.print(f"[red]error[/red] {escape(f'[import.write_failed] {exc}')}", highlight=False)
        raise typer.Exit(1) from exc
    if as_json:
        typer.echo(json.dumps({"out": str(out), "source": kind, **report.to_dict()}, indent=2))
        return
    _print_report(report.summary, report.problems, report.ok)
    console.print(f"wrote {escape(str(out))} ({kind})")


def register(app: typer.Typer) -> None:
    app.command("import")(import_command)
