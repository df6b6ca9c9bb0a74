"""Which drives the accuracy benchmark's degraded mixes spoil (or leave out)."""

import pytest

from hdmap.lab.bench.degraded import DEGRADED, degraded_sessions

IDS = [f"s{i}" for i in range(10)]


def test_none_spoils_nothing() -> None:
    assert degraded_sessions("none", IDS) == {}


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_absent_leaves_out_the_drives_blind_spoils(n: int) -> None:
    blind = degraded_sessions(f"blind-{n}", IDS)
    absent = degraded_sessions(f"absent-{n}", IDS)
    assert sorted(blind) == sorted(absent)
    assert len(absent) == n and set(absent.values()) == {"absent"}
    assert "s0" not in absent  # the first drive stays a good one


def test_unknown_mix_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown degraded mix"):
        degraded_sessions("blind-4", IDS)
    assert "blind-4" not in DEGRADED
