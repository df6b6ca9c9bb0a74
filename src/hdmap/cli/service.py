"""``hdmap serve``, ``hdmap worker``, ``hdmap keys`` and ``hdmap upload``: thin shells over
:mod:`hdmap.service` (settings become options in one place; see ``hdmap.config``)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

console = Console()
err = Console(stderr=True)
keys_app = typer.Typer(help="API keys with roles (device, analyst, admin).",
                       no_args_is_help=True)
DataDir = Annotated[Path | None, typer.Option(
    "--data-dir", help="where the embedded service keeps everything (HDMAP_DATA_DIR, "
                       "default ./hdmap-data)")]


def settings_for(data_dir: Path | None = None, **overrides: Any) -> Any:
    """The settings, with command-line options winning; exported to the environment so the
    worker processes a command starts see the same ones."""
    from hdmap.config import load_settings

    if data_dir is not None:
        overrides["data_dir"] = data_dir.resolve()
    s = load_settings(**{k: v for k, v in overrides.items() if v is not None})
    os.environ["HDMAP_DATA_DIR"] = str(Path(s.data_dir).resolve())
    return s


def serve(host: Annotated[str | None, typer.Option(help="address to listen on")] = None,
          port: Annotated[int | None, typer.Option(help="port (0: any free port)")] = None,
          data_dir: DataDir = None,
          workers: Annotated[int | None, typer.Option(
              help="worker processes to start here (embedded default 1; 0 when workers run "
                   "elsewhere)")] = None,
          ssl_keyfile: Annotated[Path | None, typer.Option(
              help="serve HTTPS with this private key (PEM); phones need HTTPS for the "
                   "camera and sensors of /collect")] = None,
          ssl_certfile: Annotated[Path | None, typer.Option(
              help="the certificate (PEM) for --ssl-keyfile")] = None) -> None:
    """Run the API (uvicorn) -- and, on the embedded default, its own worker processes --
    until interrupted. With no configuration everything lives under --data-dir."""
    import uvicorn

    from hdmap.api.app import create_app
    from hdmap.service.context import AppContext
    from hdmap.service.reaper import start_reaper

    if (ssl_keyfile is None) != (ssl_certfile is None):
        err.print("[red]--ssl-keyfile and --ssl-certfile go together[/red]")
        raise typer.Exit(2)
    s = settings_for(data_dir, host=host, port=port)
    n_workers = s.embedded_workers if workers is None else workers
    ctx = AppContext(s)
    _migrate(s)
    procs = [_start_worker(s) for _ in range(n_workers)]
    stop = start_reaper(ctx)
    scheme = "https" if ssl_certfile else "http"
    err.print(f"hdmap serving on {scheme}://{s.host}:{s.port}/v1 (data in {s.data_dir}, "
              f"{'embedded' if s.embedded() else 'external services'}, "
              f"{n_workers} worker process(es) here)")
    try:
        uvicorn.run(create_app(ctx), host=s.host, port=s.port, log_level=s.log_level,
                    timeout_graceful_shutdown=5,
                    ssl_keyfile=str(ssl_keyfile) if ssl_keyfile else None,
                    ssl_certfile=str(ssl_certfile) if ssl_certfile else None)
    finally:
        stop.set()
        for p in procs:
            p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def _migrate(s: Any) -> None:
    from hdmap.config import _is_postgres
    from hdmap.store.migrate import upgrade

    url = s.map_store_url()
    if _is_postgres(url):
        upgrade(url)


def _start_worker(s: Any) -> subprocess.Popen[bytes]:
    """An embedded worker that dies with this process, however it dies (SIGKILL too:
    :mod:`hdmap.service.lifeline`)."""
    from hdmap.service.lifeline import PARENT_ENV, child_preexec

    return subprocess.Popen([sys.executable, "-m", "hdmap", "worker"],
                            env={**os.environ, "HDMAP_DATA_DIR": str(Path(s.data_dir).resolve()),
                                 PARENT_ENV: str(os.getpid())},
                            preexec_fn=child_preexec)


def worker(queues: Annotated[str, typer.Option(
               help="comma-separated: perception (GPU-capable), mapping (database)")] =
           "perception,mapping",
           concurrency: Annotated[int, typer.Option(help="processes in the pool")] = 1,
           pool: Annotated[str, typer.Option(help="prefork, solo or threads")] = "prefork",
           loglevel: Annotated[str, typer.Option(help="celery log level")] = "warning",
           beat: Annotated[bool, typer.Option(
               help="also run Celery beat (the refit every HDMAP_REFIT_INTERVAL_S; one "
                    "worker per deployment)")] = False,
           data_dir: DataDir = None) -> None:
    """A Celery worker for the job queues, with the settings of this environment (run as
    many as needed, on as many machines)."""
    s = settings_for(data_dir)
    from hdmap.service.celery import make_app
    from hdmap.service.lifeline import ORPHAN_GRACE_S, embedded_parent, watch_parent

    parent = embedded_parent()
    if parent is not None:  # started by `hdmap serve`: gone when it is
        watch_parent(parent, signal.SIGTERM, ORPHAN_GRACE_S)

    app = make_app(s)
    app.worker_main(["worker", "-Q", queues, "--concurrency", str(concurrency), "--pool", pool,
                     "--loglevel", loglevel, "--without-mingle", "--without-gossip",
                     "-n", f"hdmap-{os.getpid()}@%h", *(["--beat"] if beat else [])])


@keys_app.command("create")
def keys_create(role: Annotated[str, typer.Option(help="device, analyst or admin")],
                name: Annotated[str, typer.Option(help="a label")] = "",
                device_id: Annotated[str | None, typer.Option(
                    help="the device a device key stands for (default: one per key)")] = None,
                data_dir: DataDir = None,
                as_json: Annotated[bool, typer.Option("--json")] = False) -> None:
    """Create a key; it is printed once (only its hash is stored)."""
    from hdmap.errors import RequestError
    from hdmap.service.context import AppContext
    from hdmap.service.keys import create_key

    ctx = AppContext(settings_for(data_dir))
    try:
        p, key = create_key(ctx.engine, role, name, device_id)
    except RequestError as exc:
        err.print(f"[red]error[/red] {exc.detail}")
        raise typer.Exit(1) from exc
    if as_json:
        typer.echo(json.dumps({"key_id": p.key_id, "role": p.role, "device_id": p.device_id,
                               "key": key}))
    else:
        err.print(f"{p.role} key {p.key_id} (device {p.device_id or '-'}); keep it, it is not "
                  "shown again:")
        typer.echo(key)


@keys_app.command("list")
def keys_list(data_dir: DataDir = None) -> None:
    """Keys and their roles (never the keys themselves)."""
    from hdmap.service.context import AppContext
    from hdmap.service.keys import list_keys

    t = Table(title="API keys")
    for c in ("key id", "role", "name", "device", "created", "revoked"):
        t.add_column(c)
    for r in list_keys(AppContext(settings_for(data_dir)).engine):
        t.add_row(r["key_id"], r["role"], r["name"], r["device_id"] or "-",
                  str(r["created_at"])[:19], str(r["revoked_at"] or "")[:19])
    console.print(t)


@keys_app.command("revoke")
def keys_revoke(key_id: Annotated[str, typer.Argument(help="the key id (hdm_<id>_...)")],
                data_dir: DataDir = None) -> None:
    """Revoke a key: it opens nothing from now on."""
    from hdmap.service.context import AppContext
    from hdmap.service.keys import revoke_key

    if not revoke_key(AppContext(settings_for(data_dir)).engine, key_id):
        err.print(f"[red]error[/red] no active key {key_id}")
        raise typer.Exit(1)
    console.print(f"revoked {key_id}")


def upload(bundles: Annotated[list[Path], typer.Argument(
               help="bundle directories or .zip, or recordings hdmap import reads (a photo "
                    "folder, a GoPro, CAMM or BlackVue MP4, a video with clip.gpx beside it: "
                    "converted first)")],
           api: Annotated[str, typer.Option(envvar="HDMAP_API", help="the API's base URL, "
                                            "e.g. http://127.0.0.1:8000")],
           key: Annotated[str, typer.Option(envvar="HDMAP_API_KEY", help="a device key")],
           chunk_mb: Annotated[float, typer.Option(help="bytes per PATCH (MiB)")] = 8.0,
           follow: Annotated[bool, typer.Option(help="follow each job to its end")] = True,
           timeout: Annotated[float, typer.Option(help="seconds to follow a job")] = 3600.0,
           as_json: Annotated[bool, typer.Option("--json", help="print one JSON object")] =
           False,
           fov_deg: Annotated[float | None, typer.Option(
               "--fov-deg", min=1.0, max=179.0, help="a recording's horizontal field of view "
               "where it gives no focal length (CAMM, BlackVue, a video + GPX)")] = None,
           ) -> None:
    """Upload bundles with tus (resumes after a dropped link or a restart of this command,
    retries with backoff), then follow each job to its end. Exit 1 if any failed."""
    import tempfile

    from rich.progress import (
        BarColumn,
        DownloadColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
        TransferSpeedColumn,
    )

    from hdmap.bundle.importers import ImportOptions, as_bundles
    from hdmap.cli.main import _fail, read_options
    from hdmap.client import ClientError, Uploader
    from hdmap.errors import BundleError

    up = Uploader(api, key, chunk_bytes=int(chunk_mb * 1024 * 1024))
    results: list[dict[str, Any]] = []
    ok = True
    scratch = tempfile.TemporaryDirectory(prefix="hdmap-upload-")
    try:
        converted = dict(as_bundles(bundles, Path(scratch.name), ImportOptions(fov_deg=fov_deg),
                                    read_options=read_options()))
    except BundleError as exc:
        scratch.cleanup()
        _fail(exc, as_json)
    with scratch, Progress(TextColumn("{task.description}"), BarColumn(), DownloadColumn(),
                  TransferSpeedColumn(), TimeRemainingColumn(), console=err,
                  disable=as_json) as bar:
        for b in bundles:
            task = bar.add_task(f"{b.name[:28]}", total=None)

            def sent(done: int, total: int, t: Any = task) -> None:
                bar.update(t, completed=done, total=total)

            def state(job: dict[str, Any], t: Any = task, n: str = b.name) -> None:
                bar.update(t, description=f"{n[:14]} {job['state'][:10]}")

            try:
                res = up.upload(converted[b], sent)
                res["bundle"] = str(b)
                if follow:
                    res["job"] = up.follow(res["job_url"], timeout, state)
                    ok &= res["job"]["state"] == "succeeded"
            except ClientError as exc:
                ok = False
                res = {"bundle": str(b), "error": {"code": exc.code, "message": str(exc)}}
            results.append(res)
    if as_json:
        typer.echo(json.dumps({"uploads": results}, indent=2))
    else:
        _print_uploads(results)
    raise typer.Exit(0 if ok else 1)


def _print_uploads(results: list[dict[str, Any]]) -> None:
    t = Table(title="uploads")
    for c in ("bundle", "session", "job", "state", "adds", "deletes", "error"):
        t.add_column(c, overflow="fold")
    for r in results:
        job = r.get("job") or {}
        res = job.get("result") or {}
        e = r.get("error") or job.get("error") or {}
        t.add_row(Path(r.get("bundle", "")).name[:20], str(r.get("session_id", ""))[:12],
                  str(r.get("job_id", ""))[-8:], str(job.get("state", "-")),
                  str(len(res.get("adds", []))) if res else "-",
                  str(len(res.get("deletes", []))) if res else "-",
                  f"{e.get('code', '')} {e.get('message', '')}"[:60] if e else "")
    console.print(t)


def register(app: typer.Typer) -> None:
    app.command()(serve)
    app.command()(worker)
    app.command()(upload)
    app.add_typer(keys_app, name="keys")



def process_bundles(paths: list[Path], map_url: str | None, dry_run: bool, as_json: bool,
                    perception: str, models: Path | None,
                    fov_deg: float | None = None, evidence: bool = False,
                    data_dir: Path | None = None) -> None:
    """``hdmap process BUNDLE... --map URL [--dry-run]``: each bundle through the same
    application layer as the workers (validate, perceive, map), in recording order, with
    progress bars; a summary of what changed (or would change)."""
    import tempfile

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from hdmap.bundle.importers import ImportOptions, as_bundles
    from hdmap.errors import HdmapError, warnings_payload
    from hdmap.service.context import AppContext
    from hdmap.service.evidence import store_perceived
    from hdmap.service.process import map_session, perceive_file

    if map_url is None:
        err.print("[red]error[/red] give the map with --map (a SQLite file or a postgresql:// "
                  "URL), or pass one directory written by hdmap sim")
        raise typer.Exit(2)
    if perception != "onnx":
        err.print("[red]error[/red] real bundles are processed with --perception onnx (the "
                  "oracle needs a simulation's truth)")
        raise typer.Exit(2)
    s = settings_for(data_dir, map_url=map_url, models_dir=str(models) if models else None,
                     evidence=evidence)
    ctx = AppContext(s)
    rows: list[dict[str, Any]] = []
    failed = 0
    with tempfile.TemporaryDirectory(prefix="hdmap-process-") as scratch, Progress(
            TextColumn("{task.description:<24}"), BarColumn(), MofNCompleteColumn(),
            console=err, disable=as_json) as bar:
        total = bar.add_task("bundles", total=len(paths))
        for k, path in enumerate(paths):
            task = bar.add_task(f"{path.name[:22]}", total=100)
            try:  # a recording (photos, an MP4, a video + track) is converted first, as import
                ((_, bundle),) = as_bundles([path], Path(scratch) / str(k),
                                            ImportOptions(fov_deg=fov_deg), ctx.read_options)
                def moved(_stage: str, fraction: float, t: Any = task) -> None:
                    bar.update(t, completed=5 + 85 * fraction)

                def validated(t: Any = task) -> None:
                    bar.update(t, completed=5)

                perceived = perceive_file(ctx, bundle, progress=moved, validated=validated)
                if evidence and not dry_run:  # the images, as the perception task keeps them
                    store_perceived(ctx, perceived)
                r = map_session(ctx, perceived, dry_run=dry_run)
                bar.update(task, completed=100)
                rows.append({"bundle": str(path), "session_id": r.session_id,
                             "applied": r.applied and not dry_run, "adds": r.adds,
                             "deletes": r.deletes, "keeps": len(r.keeps), "counts": r.counts,
                             "timings_s": r.timings_s, **warnings_payload(r.warnings)})
            except HdmapError as exc:
                failed += 1
                rows.append({"bundle": str(path), "error": {
                    "code": exc.code, "message": str(exc)[:500],
                    "problems": exc.problems_dict()[:20]}})
            bar.advance(total)
    if as_json:
        typer.echo(json.dumps({"dry_run": dry_run, "sessions": rows}, indent=2))
    else:
        t = Table(title=("would change (dry run: nothing written)" if dry_run else
                         f"applied to {map_url}"))
        for c in ("bundle", "session", "adds", "deletes", "keeps", "note"):
            t.add_column(c, overflow="fold")
        for row in rows:
            e = row.get("error")
            t.add_row(Path(row["bundle"]).name[:24], str(row.get("session_id", "-"))[:12],
                      str(len(row.get("adds", []))) if not e else "-",
                      str(len(row.get("deletes", []))) if not e else "-",
                      str(row.get("keeps", "-")) if not e else "-",
                      f"[red]{e['code']}[/red] {e['message'][:80]}" if e else
                      ("already applied" if not row["applied"] and not dry_run else ""))
        console.print(t)
    raise typer.Exit(1 if failed else 0)
