"""``hdmap bench accuracy --work DIR``: the simulated drives are made once and reused by a
run with the same options (the same figures, no file written again); other options make
them again."""

from __future__ import annotations

from pathlib import Path

from hdmap.bench.accuracy import AccuracyOptions, run


def _mtimes(d: Path) -> dict[str, int]:
    return {str(p.relative_to(d)): p.stat().st_mtime_ns for p in sorted(d.rglob("*"))
            if p.is_file()}


def test_the_work_directory_is_reused_when_the_options_match(tmp_path: Path) -> None:
    opts = AccuracyOptions(ks=(2,), seed=3, duration_s=12.0, fps=5.0, rules=("visible",))
    first = run(opts, tmp_path)
    before = _mtimes(tmp_path / "bundles")
    again = run(opts, tmp_path)
    assert again["rows"] == first["rows"]
    assert _mtimes(tmp_path / "bundles") == before  # nothing simulated again
    other = run(AccuracyOptions(ks=(2,), seed=4, duration_s=12.0, fps=5.0,
                                rules=("visible",)), tmp_path)
    assert other["setup"]["seed"] == 4
    assert _mtimes(tmp_path / "bundles") != before  # another world: made again
