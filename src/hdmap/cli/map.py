"""``hdmap db upgrade`` and ``hdmap map import|export|refit``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

console = Console()
err = Console(stderr=True)
db_app = typer.Typer(help="The map database.", no_args_is_help=True)
map_app = typer.Typer(help="HD-map files in and out.", no_args_is_help=True)
MapOpt = Annotated[str, typer.Option("--map", envvar="HDMAP_MAP_URL",
                                     help="postgresql://... URL or a SQLite file path")]


@db_app.command("upgrade")
def db_upgrade(url: MapOpt, revision: Annotated[str, typer.Option(help="target")] = "head",
               ) -> None:
    """Create or migrate the map database (PostGIS: Alembic migrations; SQLite: its schema)."""
    from hdmap.errors import InfraError
    from hdmap.store.migrate import upgrade

    try:
        console.print(f"map database at revision {upgrade(url, revision)}")
    except (InfraError, OSError) as exc:
        err.print(f"[red]error[/red] {exc}")
        raise typer.Exit(1) from exc


@map_app.command("import")
def map_import(
        file: Annotated[Path, typer.Argument(help=".shp, .gpkg, .geojson or Lanelet2 .osm")],
        url: MapOpt,
        class_field: Annotated[str, typer.Option(help="attribute holding the class")] = "class",
        id_field: Annotated[str, typer.Option(help="attribute holding the id")] = "id",
        class_map: Annotated[Path | None, typer.Option(
            help="JSON: {\"class_field\", \"mapping\": {source: class}, \"id_field\", "
                 "\"default\"}")] = None,
        layer: Annotated[str | None, typer.Option(help="layer (GeoPackage)")] = None) -> None:
    """Import a surveyed HD map into the map database (all or nothing)."""
    from rich.progress import Progress

    from hdmap.store.mapfiles import (
        ClassMap,
        ImportStats,
        count_features,
        is_lanelet2,
        read_features,
        read_lanelet2,
    )
    from hdmap.store.open import open_store

    if not file.exists():
        err.print(f"[red]error[/red] {file} does not exist")
        raise typer.Exit(1)
    try:
        cm = ClassMap.load(class_map) if class_map else ClassMap(class_field, {}, id_field)
        store = open_store(url)
        stats = ImportStats()
        with Progress(console=err) as bar:
            if is_lanelet2(file):
                rows = list(read_lanelet2(file, cm.mapping or None))
                stats.read = stats.imported = len(rows)
            else:
                task = bar.add_task(f"reading {file.name}", total=count_features(file, layer))
                rows = list(read_features(file, cm, layer, stats,
                                          lambda done, _: bar.update(task, completed=done)))
            task2 = bar.add_task("writing (one transaction)", total=len(rows))
            n = store.import_objects([o for o, _ in rows], [a for _, a in rows])
            bar.update(task2, completed=n)
    except (ValueError, KeyError) as exc:
        err.print(f"[red]error[/red] {exc}")
        raise typer.Exit(1) from exc
    except Exception as exc:
        if "unique" in str(exc).lower() or "duplicate" in str(exc).lower():
            err.print(f"[red]error[/red] an object id in {file} is already in the map; nothing "
                      "was imported")
            raise typer.Exit(1) from exc
        raise
    skipped = sum(stats.skipped_class.values())
    console.print(f"imported {n} objects from {file} ({stats.read} read, {skipped} with an "
                  f"unmapped class, {stats.skipped_geometry} without geometry)")
    if stats.skipped_class:
        console.print("unmapped classes: " + ", ".join(
            f"{k} ({v})" for k, v in sorted(stats.skipped_class.items())))


@map_app.command("export")
def map_export(url: MapOpt, out: Annotated[Path, typer.Argument(help="output file")],
               fmt: Annotated[str, typer.Option("--format", help="geojson, shp or gpkg")] =
               "geojson",
               include_deleted: Annotated[bool, typer.Option(
                   "--all", help="deleted objects too")] = False) -> None:
    """Export the current map (active objects unless --all)."""
    from hdmap.store.mapfiles import FORMATS, write_objects
    from hdmap.store.open import open_store

    if fmt not in FORMATS:
        err.print(f"[red]error[/red] unknown format {fmt!r}; use one of {', '.join(FORMATS)}")
        raise typer.Exit(1)
    objs = [o for o in open_store(url).all_objects() if include_deleted or o.status == "active"]
    n = write_objects(objs, out, fmt)
    console.print(f"wrote {n} objects to {out}")


@map_app.command("refit")
def map_refit(url: MapOpt, tolerance: Annotated[float | None, typer.Option(
        help="replay only if a model parameter moved by more than this "
             "(default HDMAP_REFIT_TOLERANCE)")] = None) -> None:
    """Refit the detection model to every stored session and, if it moved, replay the map
    with it (the periodic step of the incremental apply, HDMAP_APPLY_MODE=incremental)."""
    from hdmap.config import load_settings
    from hdmap.errors import HdmapError
    from hdmap.service.options import pipeline_options
    from hdmap.store.open import open_store

    params = pipeline_options(load_settings()).params
    store = open_store(url)
    do = getattr(store, "refit", None)
    if do is None:
        err.print("[red]error[/red] this store keeps no incremental state (use SQLite or "
                  "PostGIS)")
        raise typer.Exit(1)
    try:
        r = do(params, params.refit_tolerance if tolerance is None else tolerance)
    except HdmapError as exc:
        err.print(f"[red]error[/red] {exc}")
        raise typer.Exit(1) from exc
    console.print(f"refit on {r.sessions} sessions: largest parameter change {r.change:.4g}; "
                  + ("replayed the map with the new model" if r.replayed
                     else "within the tolerance, map unchanged"))


def register(app: typer.Typer) -> None:
    app.add_typer(db_app, name="db")
    app.add_typer(map_app, name="map")
