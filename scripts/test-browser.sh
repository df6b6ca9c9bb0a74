#!/usr/bin/env bash
# The browser the viewer tests drive (tests/browser): Debian's chromium at /usr/bin/chromium,
# installed with apt when missing. playwright (pip, dev extra) talks to it; we never run
# `playwright install` (no browser download).
set -euo pipefail
if [ ! -x /usr/bin/chromium ]; then
  echo "== installing chromium (apt)"
  export DEBIAN_FRONTEND=noninteractive
  apt-get install -y -q chromium >/dev/null \
    || { apt-get update -q >/dev/null && apt-get install -y -q chromium >/dev/null; }
fi
