"""Regenerate tests/data/example_bundle (deterministic).

Usage: python scripts/make_example_bundle.py [OUT_DIR]
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

from hdmap.bundle.example import write_example_bundle

if __name__ == "__main__":
    default = Path(__file__).parents[1] / "tests" / "data" / "example_bundle"
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else default
    if out.exists():
        shutil.rmtree(out)
    write_example_bundle(out)
    print(f"wrote {out}")
