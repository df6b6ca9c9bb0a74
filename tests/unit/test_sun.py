"""The sun's elevation against an independent implementation (astral), and a session's light
from its manifest or, when the manifest is silent, from the sun."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest
from astral import Observer
from astral.sun import elevation

from hdmap.geo.sun import light_at, sun_elevation_deg
from hdmap.pipeline.run import session_light

CALGARY = (51.045, -114.0745)


def ns(when: dt.datetime) -> int:
    return int(when.timestamp() * 1e9)


@pytest.mark.parametrize("lat, lon", [CALGARY, (-33.87, 151.21), (64.13, -21.9), (1.35, 103.8)])
def test_elevation_agrees_with_astral(lat: float, lon: float) -> None:
    start = dt.datetime(2026, 1, 3, 0, 17, tzinfo=dt.UTC)
    worst = 0.0
    for k in range(0, 365 * 24, 37):  # every 37 hours through a year
        when = start + dt.timedelta(hours=k)
        ours = sun_elevation_deg(lat, lon, ns(when))
        theirs = elevation(Observer(lat, lon), when, with_refraction=False)
        worst = max(worst, abs(ours - theirs))
    assert worst < 0.5


def test_known_answers() -> None:
    # solstice noons in Calgary: 90 - 51.045 +- 23.44 degrees
    june = max(sun_elevation_deg(*CALGARY, ns(dt.datetime(2026, 6, 21, 17, tzinfo=dt.UTC)
                                             + dt.timedelta(minutes=m))) for m in range(300))
    assert june == pytest.approx(62.4, abs=0.3)
    assert light_at(*CALGARY, ns(dt.datetime(2026, 12, 13, 7, tzinfo=dt.UTC))) == "night"
    assert light_at(*CALGARY, ns(dt.datetime(2026, 12, 13, 19, tzinfo=dt.UTC))) == "day"
    # 13 Dec 2026, Calgary: sunset about 23:30 UTC; civil dusk ends about 00:10 UTC
    assert light_at(*CALGARY, ns(dt.datetime(2026, 12, 13, 23, 50, tzinfo=dt.UTC))) == "dusk"


def test_session_light_prefers_the_manifest_then_the_sun() -> None:
    llh = np.array([[CALGARY[0], CALGARY[1], 1030.0]] * 3)
    night = np.full(3, ns(dt.datetime(2026, 12, 13, 7, tzinfo=dt.UTC)), dtype=np.int64)
    assert session_light({}, llh, night) == "night"
    assert session_light({"conditions": {"light": "day"}}, llh, night) == "day"
    assert session_light({"conditions": {"light": "sunny"}}, llh, night) == "night"
    assert session_light({}, np.full((2, 3), np.nan), night[:2]) == "day"
