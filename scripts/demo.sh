#!/usr/bin/env bash
# Quick start (a): set up and run the demo -- the whole service on the embedded default
# (API, worker processes, SQLite map and broker, local blobs; no servers to install): a
# simulated Calgary block with planted changes, drives uploaded through the API with tus,
# jobs followed, changes read back through the API and scored. Writes demo-out/report.json,
# demo-out/*.png and demo-out/viewer.html. Extra arguments go to `hdmap demo` (e.g.
# --perception oracle for a run without rendering, --sessions 8).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup-env.sh api
rm -rf demo-out
.venv/bin/hdmap demo --out demo-out "$@"
