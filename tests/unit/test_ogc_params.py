"""OGC API - Features query parameters: known answers from the standard's own examples."""

from __future__ import annotations

from datetime import UTC, datetime

import pytest

from hdmap.api.ogc import (
    LIMIT_MAX,
    ns_of,
    parse_bbox,
    parse_datetime,
    parse_limit,
    parse_offset,
    rfc3339,
)
from hdmap.errors import RequestError
from hdmap.mapping.history import Box, TimeRange


def _ns(*a: int) -> int:
    return int(datetime(*a, tzinfo=UTC).timestamp()) * 10**9  # type: ignore[misc]


def test_bbox_is_lon_lat_first_with_optional_heights() -> None:
    assert parse_bbox("-114.08,51.04,-114.06,51.05") == Box(51.04, -114.08, 51.05, -114.06)
    assert parse_bbox("-114.08,51.04,1000,-114.06,51.05,1100") == Box(
        51.04, -114.08, 51.05, -114.06, 1000.0, 1100.0)
    assert parse_bbox(None) is None and parse_bbox("") is None


@pytest.mark.parametrize("text", ["1,2,3", "1,2,3,4,5", "a,b,c,d", "0,91,1,92", "0,10,1,5",
                                  "160.6,-55.95,-170,-25.89", "0,0,5,1,1,4", "nan,0,1,1",
                                  "-181,0,1,1"])
def test_bad_bboxes_are_400(text: str) -> None:
    with pytest.raises(RequestError) as e:
        parse_bbox(text)
    assert e.value.status == 400 and e.value.code == "request.bbox"


def test_datetime_instants_intervals_and_open_ends() -> None:
    t = _ns(2018, 2, 12, 23, 20, 50)
    assert parse_datetime("2018-02-12T23:20:50Z") == TimeRange(t, t)
    assert parse_datetime("2018-02-12T23:20:50.5Z") == TimeRange(t + 5 * 10**8, t + 5 * 10**8)
    assert parse_datetime("2018-02-13T00:20:50+01:00") == TimeRange(t, t)
    a, b = _ns(2018, 2, 12), _ns(2018, 3, 18, 12, 31, 12)
    assert parse_datetime("2018-02-12T00:00:00Z/2018-03-18T12:31:12Z") == TimeRange(a, b)
    assert parse_datetime("../2018-03-18T12:31:12Z") == TimeRange(None, b)
    assert parse_datetime("2018-02-12T00:00:00Z/..") == TimeRange(a, None)
    assert parse_datetime("2018-02-12T00:00:00Z/") == TimeRange(a, None)
    day = parse_datetime("2018-02-12")  # a bare date: the whole UTC day
    assert day == TimeRange(a, a + 86_400 * 10**9 - 1000)
    assert parse_datetime(None) is None


@pytest.mark.parametrize("text", ["yesterday", "2018-02-12T23:20:50", "../..", "a/b/c",
                                  "2018-03-01T00:00:00Z/2018-02-01T00:00:00Z", "/"])
def test_bad_datetimes_are_400(text: str) -> None:
    with pytest.raises(RequestError) as e:
        parse_datetime(text)
    assert e.value.status == 400 and e.value.code == "request.datetime"


def test_limit_default_range_and_clamp() -> None:
    assert parse_limit(None) == 10 and parse_limit("1") == 1
    assert parse_limit("10000") == LIMIT_MAX and parse_limit("250000") == LIMIT_MAX
    for bad in ("0", "-3", "ten", "1.5"):
        with pytest.raises(RequestError):
            parse_limit(bad)
    assert parse_offset(None) == 0 and parse_offset("20") == 20
    with pytest.raises(RequestError):
        parse_offset("-1")


def test_rfc3339_round_trip() -> None:
    t = ns_of(datetime(2026, 12, 12, 10, 0, 0, 123456, tzinfo=UTC))
    assert rfc3339(t) == "2026-12-12T10:00:00.123456Z"
    assert rfc3339(_ns(2026, 12, 12, 10)) == "2026-12-12T10:00:00Z"
    assert parse_datetime(rfc3339(t)) == TimeRange(t, t)
    assert rfc3339(None) is None
