#!/usr/bin/env bash
# The real GoPro clip of tests/data/real_drive/README.md, too large to commit beside the Lund
# photos: gopro/gpmf-parser's samples/max-heromode.mp4 (a GoPro MAX in hero mode, carried on a
# 10 s walk, GPS5 at 18 Hz; "Apache License 2.0 or MIT", LICENSE.txt there) at the commit the
# tests were written against, checked by its sha256.
#
# usage: bash scripts/fetch_real_samples.sh [GPMF_PARSER_GIT_DIR]
#   with a local clone (or bare mirror) of gopro/gpmf-parser: read from it, else download.
set -euo pipefail
COMMIT=9a7150632892c7356c91145c889016f07b0ed48d
SHA256=8e8fa98887f86119be1b886762b1080a92afb6cc146db719a238bdcba908277b
here="$(cd "$(dirname "$0")/.." && pwd)"
dest="$here/tests/data/real_drive/gopro/max-heromode.mp4"
mkdir -p "$(dirname "$dest")"
tmp="$dest.partial"
if [ "${1:-}" != "" ]; then
    git --git-dir="$1" show "$COMMIT:samples/max-heromode.mp4" > "$tmp"
else
    curl -fsSL -o "$tmp" \
        "https://raw.githubusercontent.com/gopro/gpmf-parser/$COMMIT/samples/max-heromode.mp4"
fi
echo "$SHA256  $tmp" | sha256sum -c --quiet -
mv "$tmp" "$dest"
echo "wrote $dest"
