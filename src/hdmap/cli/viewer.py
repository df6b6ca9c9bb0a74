"""``hdmap viewer export``: the standalone map viewer of a running service."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, NoReturn

import typer
from rich.console import Console
from rich.markup import escape

console = Console()
err = Console(stderr=True)
viewer_app = typer.Typer(help="The map viewer (served at /viewer by hdmap serve).",
                         no_args_is_help=True)


def fail(code: str, message: str, cause: BaseException | None = None) -> NoReturn:
    """``error [code] message`` on stderr (text, never markup), exit 1."""
    err.print(f"[red]error[/red] {escape(f'[{code}] {message}')}", highlight=False,
              soft_wrap=True)
    raise typer.Exit(1) from cause


@viewer_app.command("export")
def viewer_export(
        out: Annotated[Path, typer.Option("--out", help="the HTML file to write")],
        api: Annotated[str, typer.Option(envvar="HDMAP_API",
                                         help="the service's root URL")] = "http://127.0.0.1:8000",
        key: Annotated[str, typer.Option(envvar="HDMAP_API_KEY",
                                         help="an analyst or admin API key")] = "",
        bbox: Annotated[str | None, typer.Option(help="W,S,E,N in degrees (CRS84)")] = None,
        title: Annotated[str, typer.Option(help="the page's title")] = "hdmap map viewer",
        tile_url: Annotated[str | None, typer.Option(
            help="an XYZ basemap template (needs the network when opened); none by default")]
        = None,
) -> None:
    """Read the objects, changes and sessions through the API and write them into one HTML
    file that works offline (file://), without review buttons."""
    from hdmap.viewer.export import ViewerFetchError, export_viewer

    box: list[float] | None = None
    if bbox:
        try:
            box = [float(v) for v in bbox.split(",")]
        except ValueError:
            box = None
        if box is None or len(box) != 4:
            fail("viewer.bad_bbox", f"--bbox {bbox}: four numbers W,S,E,N")
    if not key:
        fail("auth.missing_key", "give --key (or HDMAP_API_KEY): hdmap keys create --role "
             "analyst")
    try:
        n = export_viewer(api, key, out, title=title, bbox=box, tile_url=tile_url)
    except ViewerFetchError as exc:
        fail(exc.code, str(exc), exc)
    except OSError as exc:
        fail("viewer.write_failed", str(exc), exc)
    console.print(f"{out}: {n['objects']} objects, {n['changes']} changes, "
                  f"{n['sessions']} sessions")


def register(app: typer.Typer) -> None:
    app.add_typer(viewer_app, name="viewer")
