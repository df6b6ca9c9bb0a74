"""Schemathesis hooks for tests/reliability/test_fuzz_api.py (``SCHEMATHESIS_HOOKS``): a zip
body is sent as the bytes generated for it (``/v1/bundles`` documents ``application/zip``)."""

from __future__ import annotations

import schemathesis

schemathesis.serializer.alias("application/zip", "application/octet-stream")
