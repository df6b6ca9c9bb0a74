"""Task shells. A BundleError is the user's: returned as data, never retried. An InfraError is
ours: retried with exponential backoff."""

from __future__ import annotations

from typing import Any

from hdmap.bundle.validate import validate
from hdmap.errors import InfraError
from workers.app import app


@app.task(name="hdmap.validate_bundle", bind=True, autoretry_for=(InfraError,),
          retry_backoff=True, retry_backoff_max=300, max_retries=8)
def validate_bundle(self: Any, path: str) -> dict[str, Any]:
    """Validate the bundle at ``path``; the report (ok, summary, problems) is the result."""
    report, _ = validate(path)
    return report.to_dict()
