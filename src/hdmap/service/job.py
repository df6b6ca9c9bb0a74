"""A job as a record: its states, its two phases, and how the API shows it (the store that
moves it between states is :mod:`hdmap.service.jobs`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, Literal

from hdmap.service.db import as_utc

Phase = Literal["perception", "mapping"]
STATES = ("queued", "validating", "perceiving", "mapping", "succeeded", "failed", "cancelled")
RUNNING = ("validating", "perceiving", "mapping")
TERMINAL = ("succeeded", "failed", "cancelled")
PHASE_STATES: dict[Phase, tuple[str, ...]] = {"perception": ("queued", "validating",
                                                             "perceiving"),
                                              "mapping": ("mapping",)}
WAITING: dict[Phase, str] = {"perception": "queued", "mapping": "mapping"}


@dataclass(slots=True)
class Job:
    job_id: str
    session_id: str
    device_id: str
    state: str
    stage: str | None
    progress: float
    attempts: int
    error_code: str | None
    error_message: str | None
    problems: list[Any] | None
    timings: dict[str, Any]
    counts: dict[str, Any]
    result: dict[str, Any] | None
    claimed_by: str | None
    heartbeat_at: datetime | None
    published_at: datetime | None
    created_at: datetime
    updated_at: datetime
    finished_at: datetime | None
    links: dict[str, str] = field(default_factory=dict)

    @staticmethod
    def from_row(r: Any) -> Job:
        m = dict(r._mapping)
        for k in ("heartbeat_at", "published_at", "created_at", "updated_at", "finished_at"):
            m[k] = as_utc(m[k])
        return Job(**m)

    @property
    def phase(self) -> Phase:
        return "mapping" if self.state == "mapping" else "perception"

    def to_dict(self) -> dict[str, Any]:
        """The job as the API shows it."""
        def iso(t: datetime | None) -> str | None:
            return None if t is None else t.isoformat().replace("+00:00", "Z")

        return {"job_id": self.job_id, "session_id": self.session_id,
                "device_id": self.device_id, "state": self.state, "stage": self.stage,
                "progress": round(self.progress, 4), "attempts": self.attempts,
                "error": None if self.error_code is None else {
                    "code": self.error_code, "message": self.error_message,
                    "problems": self.problems or []},
                "timings": self.timings, "counts": self.counts, "result": self.result,
                "quarantine": quarantine_of(self.result),
                "created_at": iso(self.created_at), "updated_at": iso(self.updated_at),
                "finished_at": iso(self.finished_at), "links": self.links}


def quarantine_of(result: dict[str, Any] | None) -> dict[str, Any] | None:
    """The session check's flag in a job's result (code and message), or None: a
    quarantined session's job succeeds, but its misses and adds do not reach the map."""
    q = (result or {}).get("quarantine")
    return q if isinstance(q, dict) else None
