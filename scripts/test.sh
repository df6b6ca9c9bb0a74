#!/usr/bin/env bash
# Quick start (b): set up everything the tests need, then run them. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup-env.sh dev,api,worker,train
bash scripts/test-services.sh
bash scripts/test-browser.sh
bash scripts/test-tools.sh
set +e
.venv/bin/python -m pytest "$@"
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
  echo "pytest collected no tests: treating that as a failure" >&2
  exit 1
fi
exit "$rc"
