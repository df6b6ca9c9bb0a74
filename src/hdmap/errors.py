"""Errors as data.

Two families, handled differently everywhere:

* :class:`BundleError` -- the user's problem (a bad bundle). It carries one or more
  :class:`Problem` records with a stable ``code``; it is recorded on the job and never retried.
* :class:`InfraError` -- ours (database down, S3 timeout). Workers retry it with backoff.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Literal

Severity = Literal["error", "warning"]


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


class HdmapError(Exception):
    """Base of every error hdmap raises on purpose."""


class BundleError(HdmapError):
    """The bundle (user input) is unusable. Never retried."""

    def __init__(self, problems: list[Problem] | Problem) -> None:
        self.problems = [problems] if isinstance(problems, Problem) else list(problems)
        super().__init__("; ".join(str(p) for p in self.problems))

    @property
    def code(self) -> str:
        return self.problems[0].code


class InfraError(HdmapError):
    """A dependency of ours failed (database, object storage, broker). Retried with backoff."""
