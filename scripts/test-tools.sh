#!/usr/bin/env bash
# The independent parsers the import tests compare against (tests/unit/test_import_*.py):
# exiftool (Debian's libimage-exiftool-perl) and mapillary_tools. mapillary_tools pins
# jsonschema~=4.17, which conflicts with hdmap's jsonschema>=4.20, so it goes into .venv
# without its dependencies (the parsers the tests use need none beyond what hdmap has).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
if ! command -v exiftool >/dev/null; then
  echo "== installing exiftool (apt)"
  export DEBIAN_FRONTEND=noninteractive
  apt-get install -y -q libimage-exiftool-perl >/dev/null \
    || { apt-get update -q >/dev/null && apt-get install -y -q libimage-exiftool-perl >/dev/null; }
fi
if ! .venv/bin/python -c "import mapillary_tools" 2>/dev/null; then
  echo "== installing mapillary_tools (no dependencies)"
  .venv/bin/python -m pip install -q --no-deps "mapillary_tools==0.14.7"
fi
# what its GPMF, CAMM and EXIF parsers import (its other dependencies are not needed)
if ! .venv/bin/python -c "import mapillary_tools.gpmf.gpmf_parser, mapillary_tools.camm.camm_parser" 2>/dev/null; then
  .venv/bin/python -m pip install -q "construct~=2.10.0" gpxpy pynmea2
fi
