"""A perception plug-in for the fault tests (``HDMAP_PERCEPTION=tests.reliability.plugins:
faulty_oracle``): the simulator's oracle (``HDMAP_SIM_DIR``), slowed by
``HDMAP_TEST_PERCEPTION_DELAY_S`` seconds for the sessions named in
``HDMAP_TEST_SLOW_SESSIONS`` (spread over progress calls, so the job sits in ``perceiving``
long enough to be killed there; ``*``: every session), and a process killer for the
sessions named in ``HDMAP_TEST_POISON_SESSIONS`` (comma separated): the bundle that kills
every worker that touches it (SIGKILL, as the kernel's OOM killer or a segfaulting decoder
would)."""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hdmap.bundle.model import Session
from hdmap.config import Settings
from hdmap.lab.demo import oracle_perception
from hdmap.ports import Detections, Perception


class FaultyOracle:
    def __init__(self, inner: Perception, delay_s: float, slow: set[str],
                 poison: set[str]) -> None:
        self.inner, self.delay_s, self.slow, self.poison = inner, delay_s, slow, poison
        self.name = "faulty-oracle"

    def detect(self, session: Session, frames: NDArray[np.int64], *, poses: Any = None,
               progress: Callable[[int, int], None] | None = None) -> Detections:
        if session.session_id in self.poison:
            os.kill(os.getpid(), signal.SIGKILL)
        steps = 20 if session.session_id in self.slow or "*" in self.slow else 0
        for i in range(steps):
            time.sleep(self.delay_s / steps)
            if progress is not None:
                progress(i, steps)
        return self.inner.detect(session, frames, poses=poses, progress=progress)


def faulty_oracle(settings: Settings) -> Perception:
    def names(var: str) -> set[str]:
        return {s for s in os.environ.get(var, "").split(",") if s}

    return FaultyOracle(oracle_perception(settings),
                        float(os.environ.get("HDMAP_TEST_PERCEPTION_DELAY_S", "0")),
                        names("HDMAP_TEST_SLOW_SESSIONS"), names("HDMAP_TEST_POISON_SESSIONS"))


class NoPerception:
    """Detects nothing, at once: the service's own cost per job (``scripts/bench_load.py``:
    ``HDMAP_PERCEPTION=tests.reliability.plugins:no_perception``)."""

    name = "none"

    def detect(self, session: Session, frames: NDArray[np.int64], *, poses: Any = None,
               progress: Callable[[int, int], None] | None = None) -> Detections:
        return Detections.empty()


def no_perception(settings: Settings) -> Perception:
    return NoPerception()
