"""Task shells: ids and keys in, the same functions the CLI calls, plain data out.
A BundleError is the user's: returned as data (with its stable code), never retried.
An InfraError is ours (database down, storage timeout): retried with exponential backoff."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from hdmap.bundle.validate import validate
from hdmap.config import load_settings
from hdmap.errors import BundleError, InfraError, Problem
from workers.app import app

RETRY = {"autoretry_for": (InfraError,), "retry_backoff": True, "retry_backoff_max": 300,
         "max_retries": 8}


@app.task(name="hdmap.validate_bundle", bind=True, **RETRY)
def validate_bundle(self: Any, path: str) -> dict[str, Any]:
    """Validate the bundle at ``path``; the report (ok, summary, problems) is the result."""
    report, _ = validate(path)
    return report.to_dict()


@app.task(name="hdmap.process_bundle", bind=True, **RETRY)
def process_bundle(self: Any, bundle_key: str) -> dict[str, Any]:
    """Fetch the bundle stored at ``bundle_key``, run the pipeline with the ONNX models
    against the map store of the settings, and return what changed."""
    from hdmap.perception.onnx import load_models
    from hdmap.pipeline import process_bundle as run
    from hdmap.store.open import open_blobs, open_store

    s = load_settings()
    blobs, store = open_blobs(s), open_store(s.map_url)
    with tempfile.TemporaryDirectory(prefix="hdmap-job-") as tmp:
        local = Path(tmp) / Path(bundle_key).name
        try:
            blobs.get_file(bundle_key, local)
        except KeyError:
            return _failed([Problem("bundle.not_found", f"no stored bundle {bundle_key!r}",
                                    hint="upload the bundle before queueing its job")])
        try:
            r = run(local, load_models(), store)
        except BundleError as exc:
            return _failed(exc.problems)
    return {"ok": True, "session_id": r.session_id, "applied": r.applied, "adds": r.adds,
            "deletes": r.deletes, "keeps": len(r.keeps), "counts": r.counts,
            "timings_s": r.timings_s}


def _failed(problems: list[Problem]) -> dict[str, Any]:
    return {"ok": False, "problems": [p.to_dict() for p in problems]}
