"""Processes that die with the process that started them, however it dies.

``hdmap serve`` starts its embedded workers; a Celery worker forks its pool children. When
the parent is SIGKILLed (the OOM killer, a supervisor), nothing runs its cleanup, and the
children would go on as orphans consuming the broker of a data directory nobody serves.
Two guards, for each child:

* ``PR_SET_PDEATHSIG`` (Linux): the kernel sends the child a signal when its parent dies;
* a parent watch: a thread that sees the parent gone (``getppid()`` changed: the child was
  re-parented) and sends the same signal (other systems, and the window before the prctl).

The embedded worker gets SIGTERM (Celery's warm shutdown: it stops consuming at once and
lets its running task end), then SIGKILL ``ORPHAN_GRACE_S`` later if a task still holds it
(the job keeps its claim and the reaper re-queues it, as after any kill); a pool child gets
SIGKILL at once (its main process is gone; nobody would hear it report).
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import sys
import threading

log = logging.getLogger("hdmap.lifeline")

PR_SET_PDEATHSIG = 1
#: set by ``hdmap serve`` for the workers it starts: the pid they must not outlive
PARENT_ENV = "HDMAP_EMBEDDED_PARENT_PID"
WATCH_INTERVAL_S = 0.5
ORPHAN_GRACE_S = 10.0


def die_with_parent(sig: int) -> bool:
    """Ask the kernel for ``sig`` when this process's parent dies (Linux); False where there
    is no such call. Safe in a ``preexec_fn`` (no allocation beyond ctypes' call)."""
    if not sys.platform.startswith("linux"):
        return False
    libc = ctypes.CDLL(None, use_errno=True)
    return int(libc.prctl(PR_SET_PDEATHSIG, sig, 0, 0, 0)) == 0


def watch_parent(parent_pid: int, sig: int, kill_after_s: float | None = None,
                 interval_s: float = WATCH_INTERVAL_S) -> None:
    """A daemon thread that sends ``sig`` to this process once ``parent_pid`` is no longer
    its parent (also at once if it died before the thread started), and SIGKILL
    ``kill_after_s`` later if it is still alive then (a warm shutdown waiting on a task)."""
    def run() -> None:
        wait = threading.Event().wait
        while os.getppid() == parent_pid:
            wait(interval_s)
        log.warning("parent %d is gone: this process (%d) stops with it", parent_pid,
                    os.getpid())
        os.kill(os.getpid(), sig)
        if kill_after_s is not None:
            wait(kill_after_s)
            log.warning("still running %.0f s after its parent died: killed", kill_after_s)
            os.kill(os.getpid(), signal.SIGKILL)

    threading.Thread(target=run, daemon=True, name="hdmap-parent-watch").start()


def guard(parent_pid: int, sig: int, kill_after_s: float | None = None) -> None:
    """Both guards, for the process that calls it, against ``parent_pid``."""
    die_with_parent(sig)
    watch_parent(parent_pid, sig, kill_after_s)


def embedded_parent() -> int | None:
    """The pid of the ``hdmap serve`` that started this worker, if one did."""
    value = os.environ.get(PARENT_ENV, "")
    return int(value) if value.isdigit() else None


def child_preexec(sig: int = signal.SIGTERM) -> None:
    """``preexec_fn`` for a child that must not outlive its starter."""
    die_with_parent(sig)
