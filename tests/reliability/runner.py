"""Run ``hdmap validate PATH --json`` on many inputs fast, each in its own process.

``python -m tests.reliability.runner CASES.json`` imports the CLI once, then forks one child
per case (two at a time): each child runs the real ``hdmap`` command (``hdmap.cli.app``) with
its stdout and stderr sent to files, and is killed after the time limit. The parent reads each
child's exit status and peak RSS from ``os.wait4`` and prints one JSON list of results. So
every case is a real process with the command's own code path, without paying the start-up
(imports) for each of 150 cases. :func:`run_real_cli` runs the installed ``hdmap`` executable
itself, for the cases that must prove the entry point too.

``CASES.json`` is a list of ``{"name", "path", "args"}`` (``args`` default
``["validate", PATH, "--json"]``).
"""

from __future__ import annotations

import json
import os
import signal
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

TIMEOUT_S = 60.0
PARALLEL = 2
ESC = "\x1b"


@dataclass(slots=True)
class Result:
    name: str
    rc: int
    wall_s: float
    max_rss_mb: float
    codes: list[str] = field(default_factory=list)
    ok: bool | None = None  # the report's "ok" (None: stdout was not the report)
    traceback: bool = False
    raw_escape: bool = False  # an ESC byte in stdout or stderr
    longest_message: int = 0
    timed_out: bool = False
    stdout_tail: str = ""
    stderr_tail: str = ""


def _child(args: list[str], out: str, err: str) -> None:  # pragma: no cover - in the child
    fd_out = os.open(out, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    fd_err = os.open(err, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    os.dup2(fd_out, 1)
    os.dup2(fd_err, 2)
    code = 70
    try:
        from hdmap.cli import app

        app(args, prog_name="hdmap")
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except BaseException:  # noqa: BLE001 - print it like Python would; the test looks for it
        import traceback

        traceback.print_exc()
        code = 70
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


def _judge(name: str, status: int, wall: float, rss_kb: int, out: str, err: str,
           timed_out: bool) -> Result:
    stdout = Path(out).read_text(errors="replace")
    stderr = Path(err).read_text(errors="replace")
    rc = os.waitstatus_to_exitcode(status)
    res = Result(name=name, rc=rc, wall_s=round(wall, 3), max_rss_mb=round(rss_kb / 1024, 1),
                 traceback="Traceback" in stdout or "Traceback" in stderr,
                 raw_escape=ESC in stdout or ESC in stderr, timed_out=timed_out,
                 stdout_tail=stdout[-2000:], stderr_tail=stderr[-2000:])
    try:
        doc: Any = json.loads(stdout)
    except ValueError:
        return res
    if isinstance(doc, dict):
        problems = doc.get("problems", [])
        res.codes = [str(p.get("code")) for p in problems]
        res.ok = bool(doc.get("ok"))
        res.longest_message = max((len(str(p.get("message", ""))) for p in problems),
                                  default=0)
    return res


def _warm_up() -> None:
    """Import the CLI and run it once, so the lazy imports of its commands are done before
    the children are forked (each child then pays only for its own case)."""
    import contextlib
    import io

    from hdmap.cli import app

    for args in (["validate", "/nonexistent-hdmap-warm-up", "--json"],
                 ["inspect", "/nonexistent-hdmap-warm-up"]):
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(
                io.StringIO()), contextlib.suppress(SystemExit):
            app(args, prog_name="hdmap")


def run_forked(cases: list[dict[str, Any]], parallel: int = PARALLEL,
               timeout_s: float = TIMEOUT_S) -> list[Result]:
    """Each case in its own forked child (``parallel`` at a time); results in case order."""
    _warm_up()

    tmp = tempfile.mkdtemp(prefix="hdmap-runner-")
    pending = list(enumerate(cases))
    running: dict[int, tuple[int, float, str, str]] = {}
    results: dict[int, Result] = {}
    while pending or running:
        while pending and len(running) < parallel:
            i, case = pending.pop(0)
            args = case.get("args") or ["validate", str(case["path"]), "--json"]
            out, err = f"{tmp}/{i}.out", f"{tmp}/{i}.err"
            sys.stdout.flush()
            sys.stderr.flush()
            pid = os.fork()
            if pid == 0:  # pragma: no cover - the child
                _child([str(a) for a in args], out, err)
            running[pid] = (i, time.monotonic(), out, err)
        time.sleep(0.005)
        for pid, (i, t0, out, err) in list(running.items()):
            timed_out = time.monotonic() - t0 > timeout_s
            if timed_out:
                os.kill(pid, signal.SIGKILL)
                _, status, usage = os.wait4(pid, 0)
            else:
                done, status, usage = os.wait4(pid, os.WNOHANG)
                if done == 0:
                    continue
            del running[pid]
            results[i] = _judge(cases[i]["name"], status, time.monotonic() - t0,
                                usage.ru_maxrss, out, err, timed_out)
    return [results[i] for i in range(len(cases))]


def _spawn_and_wait(exe: str, args: list[str], out: str, err: str,
                    timeout_s: float) -> tuple[int, int, bool]:
    """posix_spawn ``exe`` with stdout/stderr to files; (wait status, ru_maxrss KiB, timed out)."""
    t0 = time.monotonic()
    with open(out, "wb") as fo, open(err, "wb") as fe:
        pid = os.posix_spawn(exe, [exe, *args], os.environ,
                             file_actions=[(os.POSIX_SPAWN_DUP2, fo.fileno(), 1),
                                           (os.POSIX_SPAWN_DUP2, fe.fileno(), 2)])
    while True:
        done, status, usage = os.wait4(pid, os.WNOHANG)
        if done:
            return status, usage.ru_maxrss, False
        if time.monotonic() - t0 > timeout_s:
            os.kill(pid, signal.SIGKILL)
            _, status, usage = os.wait4(pid, 0)
            return status, usage.ru_maxrss, True
        time.sleep(0.01)


def run_real_cli(name: str, args: list[str], timeout_s: float = TIMEOUT_S) -> Result:
    """The installed ``hdmap`` executable (beside this Python) as a plain child process.

    The executable is spawned by a small helper process (``runner.py --spawn``), not by the
    test process: Linux spawns with ``vfork`` semantics and a child's ``ru_maxrss`` starts
    from the high-water mark of the memory it was spawned from, so a child of a test process
    that had grown to 1 GB reported 1 GB whatever it used itself. The helper's own memory is
    a fresh interpreter's (~10 MB), so the figure is the command's.
    """
    import subprocess

    exe = str(Path(sys.executable).parent / "hdmap")
    tmp = tempfile.mkdtemp(prefix="hdmap-cli-")
    out, err = f"{tmp}/out", f"{tmp}/err"
    t0 = time.monotonic()
    helper = subprocess.run(
        [sys.executable, str(Path(__file__)), "--spawn", out, err, str(timeout_s), exe, *args],
        capture_output=True, text=True, timeout=timeout_s + 30, check=True)
    status, rss_kb, timed_out = json.loads(helper.stdout)
    return _judge(name, status, time.monotonic() - t0, rss_kb, out, err, timed_out)


def main(argv: list[str]) -> int:
    if argv and argv[0] == "--spawn":
        out, err, timeout_s, exe, *args = argv[1:]
        sys.stdout.write(json.dumps(_spawn_and_wait(exe, args, out, err, float(timeout_s))))
        return 0
    cases = json.loads(Path(argv[0]).read_text())
    results = run_forked(cases)
    sys.stdout.write(json.dumps([asdict(r) for r in results]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
