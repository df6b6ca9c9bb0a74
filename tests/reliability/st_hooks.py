"""Schemathesis hooks for tests/reliability/test_fuzz_api.py (``SCHEMATHESIS_HOOKS``): a zip
body is sent as the bytes generated for it (``/v1/bundles`` documents ``application/zip``,
a tus PATCH ``application/offset+octet-stream``)."""

from __future__ import annotations

import schemathesis

schemathesis.serializer.alias("application/zip", "application/octet-stream")
schemathesis.serializer.alias("application/offset+octet-stream", "application/octet-stream")
