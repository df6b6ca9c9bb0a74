#!/usr/bin/env bash
# Quick start (a): set up and run the demo. Until the full demo exists it validates and
# inspects the example bundle, and prints the frame poses of its first frames.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup-env.sh
bundle="tests/data/example_bundle"
.venv/bin/hdmap validate "$bundle"
.venv/bin/hdmap poses "$bundle" --limit 3
