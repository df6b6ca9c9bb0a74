"""Errors as data.

Every error hdmap raises on purpose is an :class:`HdmapError` with a stable ``code``. Two
families are handled differently everywhere:

* the user's problem -- :class:`BundleError` (a bad bundle: one or more :class:`Problem`
  records), :class:`RequestError` (a bad request), :class:`ConfigError` (a model or setting
  that cannot be used). Recorded on the job or returned as a 4xx, never retried.
* ours -- :class:`InfraError` (database, broker or object storage down or timing out).
  Retried with backoff; :class:`TransientError` is the kind a transaction retries at once
  (deadlock, serialisation failure, a locked SQLite file).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal

Severity = Literal["error", "warning"]
#: warnings a job keeps in its result (the first ones; ``warnings_total`` counts them all)
WARNINGS_CAP = 50


@dataclass(frozen=True, slots=True)
class Problem:
    """One finding about a bundle: a stable ``code``, where it is, and what to fix."""

    code: str
    message: str
    file: str | None = None
    row: int | None = None
    hint: str | None = None
    severity: Severity = "error"

    def to_dict(self) -> dict[str, object]:
        return {k: v for k, v in asdict(self).items() if v is not None}

    def __str__(self) -> str:
        where = self.file or ""
        if self.row is not None:
            where += f":{self.row}"
        text = f"[{self.code}] {where + ': ' if where else ''}{self.message}"
        return text + (f" -- fix: {self.hint}" if self.hint else "")


def warnings_payload(warnings: Sequence[Problem], cap: int = WARNINGS_CAP) -> dict[str, Any]:
    """What a job's result keeps of its warnings: the first ``cap`` (code, message, file,
    row, hint) under ``warnings`` and how many there were under ``warnings_total``."""
    return {"warnings": [p.to_dict() for p in warnings[:cap]],
            "warnings_total": len(warnings)}


class HdmapError(Exception):
    """Base of every error hdmap raises on purpose; ``code`` is stable, ``retry`` says whose."""

    code: str = "hdmap.error"
    retry: bool = False

    def problems_dict(self) -> list[dict[str, object]]:
        return [{"code": self.code, "message": str(self)}]


class BundleError(HdmapError):
    """The bundle (user input) is unusable. Never retried."""

    def __init__(self, problems: list[Problem] | Problem) -> None:
        self.problems = [problems] if isinstance(problems, Problem) else list(problems)
        self.code = self.problems[0].code if self.problems else "bundle.invalid"
        super().__init__("; ".join(str(p) for p in self.problems))

    def problems_dict(self) -> list[dict[str, object]]:
        return [p.to_dict() for p in self.problems]


class RequestError(HdmapError):
    """A request we refuse (HTTP 4xx): ``status``, a stable ``code``, what to fix."""

    def __init__(self, status: int, code: str, detail: str, title: str | None = None,
                 headers: dict[str, str] | None = None, **extra: Any) -> None:
        self.status, self.code, self.detail = status, code, detail
        self.title = title or code
        self.headers = headers or {}
        self.extra = extra
        super().__init__(f"[{code}] {detail}")


class ReviewError(HdmapError):
    """A review decision the rules refuse (``hdmap.mapping.review``): a stable ``code``
    (``review.not_found``, ``review.stale``, ``review.bad_transition``,
    ``review.bad_action``), what to do, and facts for the caller (``extra``). The faces say
    what each code is in their protocol (the API: 404, 412, 409, 400)."""

    def __init__(self, code: str, detail: str, **extra: Any) -> None:
        self.code, self.detail, self.extra = code, detail, extra
        super().__init__(f"[{code}] {detail}")


class ConfigError(HdmapError):
    """A setting or a model that cannot be used: an operator must fix it; never retried."""

    def __init__(self, code: str, message: str) -> None:
        self.code = code
        super().__init__(message)


class InfraError(HdmapError):
    """A dependency of ours failed (database, object storage, broker). Retried with backoff."""

    code = "infra.unavailable"
    retry = True

    def __init__(self, message: str, code: str | None = None) -> None:
        if code:
            self.code = code
        super().__init__(message)


class TransientError(InfraError):
    """A transaction lost a race (deadlock, serialisation failure, a busy SQLite file):
    run the same transaction again."""

    code = "infra.transient"


def error_code(exc: BaseException) -> str:
    return exc.code if isinstance(exc, HdmapError) else "internal.error"


class InternalError(HdmapError):
    """A state our own code should never reach (a bug or a limit of ours): recorded on the
    job with its code, not retried."""

    def __init__(self, code: str, message: str) -> None:
        self.code = code
        super().__init__(message)


def interruption(exc: BaseException) -> BaseException | None:
    """The ``SystemExit`` or ``KeyboardInterrupt`` behind an exception, if any, to raise
    again. A signal that stops the process during a C extension's import (Celery terminates
    a task whose broker connection was lost, and billiard's handler raises ``SystemExit``)
    comes out of pybind11 modules such as onnxruntime's as ``ImportError: initialization
    failed``: that is a stop to pass on, not a bad setting or a bug to record on the job."""
    seen: set[int] = set()
    cause = _behind(exc)
    while cause is not None and id(cause) not in seen:
        if isinstance(cause, (SystemExit, KeyboardInterrupt)):
            return cause
        seen.add(id(cause))
        cause = _behind(cause)
    return None


def raise_interruption(exc: BaseException) -> None:
    """Raise a new stop from ``exc`` if :func:`interruption` finds one behind it (a new one,
    so that the chain of causes has no loop); otherwise return."""
    stopped = interruption(exc)
    if stopped is not None:
        raise type(stopped)(*stopped.args) from exc


def _behind(exc: BaseException) -> BaseException | None:
    """What ``exc`` was raised from, as a traceback shows it."""
    if exc.__cause__ is not None:
        return exc.__cause__
    return None if exc.__suppress_context__ else exc.__context__
