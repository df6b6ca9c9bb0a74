"""Write the bad-input corpus (malformed bundles and logs, each with its stable code).

    python scripts/make_bad_corpus.py OUT            # write OUT/bad and OUT/good, list them
    python scripts/make_bad_corpus.py OUT --big      # the one-line CSV is 200 MB, not 8 MB
    python scripts/make_bad_corpus.py OUT --check    # and run each through `hdmap validate`
    python scripts/make_bad_corpus.py OUT --check --real-cli   # the installed executable

``--check`` runs every case as its own process (``tests/reliability/runner.py``) and prints the
figures docs/reliability.md quotes: cases, failures, time and peak RSS per case. The corpus
itself is ``tests.reliability.corpus.make_corpus`` (importable, no CLI in it).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from dataclasses import asdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from tests.reliability.corpus import Case, make_accepted, make_corpus  # noqa: E402
from tests.reliability.runner import Result, run_forked, run_real_cli  # noqa: E402


def _fault(case: Case, r: Result, must_fail: bool) -> str:
    faults = []
    if r.rc != (1 if must_fail else 0):
        faults.append(f"exit {r.rc}")
    if case.expected_code and case.expected_code not in r.codes:
        faults.append(f"no {case.expected_code}")
    if r.traceback:
        faults.append("traceback")
    if r.raw_escape:
        faults.append("raw escape")
    if r.timed_out or r.wall_s > 60:
        faults.append(f"{r.wall_s} s")
    if r.max_rss_mb > 1024:
        faults.append(f"{r.max_rss_mb} MB")
    return ", ".join(faults)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--big", action="store_true", help="a 200 MB one-line CSV")
    ap.add_argument("--check", action="store_true", help="run each case through the CLI")
    ap.add_argument("--real-cli", action="store_true",
                    help="with --check: the installed hdmap executable per case (slow)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    t0 = time.monotonic()
    bad = make_corpus(args.out / "bad", big=args.big)
    good = make_accepted(args.out / "good")
    made_s = time.monotonic() - t0
    if not args.check:
        rows = [{"name": c.name, "expected_code": c.expected_code, "path": str(c.path),
                 "upload": c.upload, "kind": c.kind, "must_pass": c in good}
                for c in bad + good]
        if args.json:
            print(json.dumps({"made_s": round(made_s, 2), "cases": rows}, indent=1))
        else:
            for r in rows:
                print(f"{r['name']:42s} {r['expected_code'] or '(accepted)':32s} {r['path']}")
            print(f"{len(bad)} bad and {len(good)} accepted inputs in {made_s:.1f} s")
        return 0
    cases = bad + good
    t1 = time.monotonic()
    if args.real_cli:
        results = [run_real_cli(c.name, ["validate", str(c.path), "--json"]) for c in cases]
    else:
        results = run_forked([{"name": c.name, "path": str(c.path)} for c in cases])
    run_s = time.monotonic() - t1
    faults = {c.name: f for c, r in zip(cases, results, strict=True)
              if (f := _fault(c, r, must_fail=c in bad))}
    times = [r.wall_s for r in results]
    slowest = max(results, key=lambda r: r.wall_s)
    biggest = max(results, key=lambda r: r.max_rss_mb)
    summary = {
        "bad_cases": len(bad), "accepted_cases": len(good), "faults": faults,
        "made_s": round(made_s, 2), "run_s": round(run_s, 1),
        "median_s": round(statistics.median(times), 3), "max_s": slowest.wall_s,
        "slowest": slowest.name, "max_rss_mb": biggest.max_rss_mb, "biggest": biggest.name,
        "runner": "installed executable" if args.real_cli else "forked from a warm runner",
    }
    if args.json:
        summary["results"] = [asdict(r) | {"stdout_tail": "", "stderr_tail": ""}
                              for r in results]
        print(json.dumps(summary, indent=1))
    else:
        for k, v in summary.items():
            print(f"{k}: {v}")
    return 1 if faults else 0


if __name__ == "__main__":
    raise SystemExit(main())
