"""The sun's elevation at a place and time, and the light it makes (day, dusk, night): what
a session's light is when its bundle does not say.

The NOAA solar position approximation (Spencer's Fourier series for the declination and the
equation of time; about 0.2 degrees near the horizon, refraction ignored), which is far finer
than the light classes need. Civil twilight (the sun 0-6 degrees below the horizon) is dusk.
"""

from __future__ import annotations

import datetime as dt
import math

DUSK_BELOW_DEG = -6.0  # civil twilight ends: night


def sun_elevation_deg(lat_deg: float, lon_deg: float, t_ns: int) -> float:
    """Elevation of the sun's centre above the horizon (degrees) at WGS84 ``lat_deg``,
    ``lon_deg`` at Unix time ``t_ns`` (UTC)."""
    when = dt.datetime.fromtimestamp(t_ns / 1e9, tz=dt.UTC)
    utc_min = when.hour * 60.0 + when.minute + (when.second + when.microsecond / 1e6) / 60.0
    # the fractional year (radians)
    g = 2.0 * math.pi / 365.0 * (when.timetuple().tm_yday - 1.0 + (utc_min / 60.0 - 12.0) / 24.0)
    decl = (0.006918 - 0.399912 * math.cos(g) + 0.070257 * math.sin(g)
            - 0.006758 * math.cos(2 * g) + 0.000907 * math.sin(2 * g)
            - 0.002697 * math.cos(3 * g) + 0.00148 * math.sin(3 * g))
    eot_min = 229.18 * (0.000075 + 0.001868 * math.cos(g) - 0.032077 * math.sin(g)
                        - 0.014615 * math.cos(2 * g) - 0.040849 * math.sin(2 * g))
    solar_min = utc_min + eot_min + 4.0 * lon_deg
    hour_angle = math.radians(solar_min / 4.0 - 180.0)
    lat = math.radians(lat_deg)
    sin_el = (math.sin(lat) * math.sin(decl)
              + math.cos(lat) * math.cos(decl) * math.cos(hour_angle))
    return math.degrees(math.asin(max(-1.0, min(1.0, sin_el))))


def light_at(lat_deg: float, lon_deg: float, t_ns: int) -> str:
    """``day`` with the sun above the horizon, ``dusk`` in civil twilight, else ``night``."""
    el = sun_elevation_deg(lat_deg, lon_deg, t_ns)
    if el > 0.0:
        return "day"
    return "dusk" if el > DUSK_BELOW_DEG else "night"

