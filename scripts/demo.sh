#!/usr/bin/env bash
# Quick start (a): set up and run the demo. Until the full demo (upload API, workers, map
# viewer) exists it validates the example bundle, then runs the whole pipeline on simulated
# drives through downtown Calgary with oracle perception and prints the map-update accuracy
# benchmark for K = 1 and 3 sessions (the full run: hdmap bench accuracy).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup-env.sh
.venv/bin/hdmap validate tests/data/example_bundle
.venv/bin/hdmap bench accuracy --k 1 --k 3 --duration 90
