"""OGC API - Features, Part 1 (Core, GeoJSON, OpenAPI 3.0): the query parameters and links.

* ``bbox``: 4 numbers (min lon, min lat, max lon, max lat) or 6 (with min and max height),
  CRS84 (longitude first). A box across the antimeridian (min lon > max lon) is refused.
* ``datetime``: an RFC 3339 instant or an interval ``start/end`` where ``..`` (or nothing)
  leaves an end open; date-times must carry a time zone (``Z`` or an offset); a bare date
  (``2026-12-12``) stands for that whole UTC day.
* ``limit``: 1 to 10,000, default 10; above the maximum the maximum is used (the standard
  says this is not an error). ``offset`` pages: each page links its ``next`` (and ``prev``).
Bad values are ``400`` problems with the codes ``request.bbox``, ``request.datetime``,
``request.limit``, ``request.parameter`` (an unknown query parameter).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from datetime import UTC, datetime, timedelta
from functools import lru_cache
from typing import Any
from urllib.parse import urlencode

import orjson
from starlette.requests import Request
from starlette.responses import JSONResponse

from hdmap.errors import RequestError
from hdmap.mapping.history import Box, TimeRange

GEOJSON = "application/geo+json"
OPENAPI_JSON = "application/vnd.oai.openapi+json;version=3.0"
CRS84 = "http://www.opengis.net/def/crs/OGC/1.3/CRS84"
CONFORMANCE = (
    "http://www.opengis.net/spec/ogcapi-features-1/1.0/conf/core",
    "http://www.opengis.net/spec/ogcapi-features-1/1.0/conf/geojson",
    "http://www.opengis.net/spec/ogcapi-features-1/1.0/conf/oas30",
)
LIMIT_DEFAULT, LIMIT_MAX = 10, 10_000
# the query syntax, checked whole (Python's float() and int() also take ' 5', '1_0', '+5',
# Arabic-Indic digits ...); the OpenAPI document declares the same patterns
NUMBER = r"-?[0-9]{1,6}(\.[0-9]{1,15})?"  # degrees, or metres for heights
BBOX_PATTERN = rf"^{NUMBER}(,{NUMBER}){{3}}(,{NUMBER},{NUMBER})?$"
INSTANT = (r"[0-9]{4}-[0-9]{2}-[0-9]{2}([Tt][0-9]{2}:[0-9]{2}:[0-9]{2}(\.[0-9]+)?"
           r"([Zz]|[+-][0-9]{2}:[0-9]{2}))?")
DATETIME_PATTERN = rf"^({INSTANT}|({INSTANT}|\.\.)?/({INSTANT}|\.\.)?)$"
INTEGER_PATTERN = r"^[0-9]{1,18}$"
_BBOX, _INSTANT = re.compile(BBOX_PATTERN), re.compile(INSTANT)
ITEMS_PARAMS = frozenset({"bbox", "datetime", "limit", "offset", "f"})
_EPOCH = datetime(1970, 1, 1, tzinfo=UTC)


class FastJSONResponse(JSONResponse):
    """JSON rendered by orjson (a page of 10,000 features in a fraction of the time)."""

    def render(self, content: Any) -> bytes:
        return orjson.dumps(content)


def parse_bbox(text: str | None) -> Box | None:
    if text is None or text == "":
        return None
    if not _BBOX.fullmatch(text):
        raise RequestError(400, "request.bbox", f"bbox {text[:100]!r}: 4 or 6 numbers separated by "
                           "commas expected (min lon, min lat, max lon, max lat)")
    v = [float(x) for x in text.split(",")]
    if not all(math.isfinite(x) for x in v):
        raise RequestError(400, "request.bbox", f"bbox {text!r}: 4 or 6 finite numbers expected")
    if len(v) == 4:
        lon0, lat0, lon1, lat1 = v
        h0: float | None = None
        h1: float | None = None
    else:
        lon0, lat0, h0, lon1, lat1, h1 = v
        if h0 > h1:
            raise RequestError(400, "request.bbox", f"bbox {text!r}: min height above max height")
    if not (-90 <= lat0 <= lat1 <= 90):
        raise RequestError(400, "request.bbox", f"bbox {text!r}: latitudes must lie in -90..90 "
                           "with the southern one first")
    if not (-180 <= lon0 <= 180 and -180 <= lon1 <= 180):
        raise RequestError(400, "request.bbox", f"bbox {text!r}: longitudes must lie in -180..180")
    if lon0 > lon1:
        raise RequestError(400, "request.bbox", f"bbox {text!r}: a box across the antimeridian is "
                           "not supported; ask for its two halves")
    return Box(lat0, lon0, lat1, lon1, h0, h1)


def ns_of(t: datetime) -> int:
    """Unix ns of an aware datetime, exact to the microsecond."""
    return (t - _EPOCH) // timedelta(microseconds=1) * 1000


def rfc3339(t_ns: int | None) -> str | None:
    """An RFC 3339 UTC string (microseconds when there are any) of Unix ns."""
    if t_ns is None:
        return None
    return _rfc3339(t_ns)


@lru_cache(maxsize=1 << 16)  # a page repeats the same few times (a revision's, sightings)
def _rfc3339(t_ns: int) -> str:
    t = _EPOCH + timedelta(microseconds=t_ns // 1000)
    return t.isoformat(timespec="microseconds" if t.microsecond else "seconds").replace(
        "+00:00", "Z")


def _instant(text: str, whole: str, end: bool = False) -> int:
    """Unix ns of an RFC 3339 date-time; a bare date is that UTC day (its first instant, or
    with ``end`` its last microsecond)."""
    if len(text) == 10 and text[4] == "-" and text[7] == "-":
        try:
            day = datetime.fromisoformat(text).replace(tzinfo=UTC)
        except ValueError:
            day = None
        if day is not None:
            return _clamped(ns_of(day + timedelta(days=1, microseconds=-1) if end else day))
    try:
        if not _INSTANT.fullmatch(text):  # fromisoformat also takes ISO 8601's other forms
            raise ValueError(text)
        t = datetime.fromisoformat(text.replace("z", "Z").replace("t", "T"))
    except ValueError:
        raise RequestError(400, "request.datetime", f"datetime {whole!r}: {text!r} is not an RFC "
                           "3339 date-time (e.g. 2026-12-12T10:00:00Z)") from None
    if t.tzinfo is None:
        raise RequestError(400, "request.datetime", f"datetime {whole!r}: {text!r} has no time "
                           "zone; add Z or an offset")
    return _clamped(ns_of(t))


def _clamped(t_ns: int) -> int:
    """``t_ns`` within int64 (1677..2262): an instant beyond them matches what they match,
    and the database's integers do not overflow."""
    return min(max(t_ns, -(2**63)), 2**63 - 1)


def parse_datetime(text: str | None) -> TimeRange | None:
    if text is None or text == "":
        return None
    if "/" not in text:
        return TimeRange(_instant(text, text), _instant(text, text, end=True))
    parts = text.split("/")
    if len(parts) != 2 or all(p in ("", "..") for p in parts):
        raise RequestError(400, "request.datetime", f"datetime {text!r}: an instant or start/end "
                           "(one end may be '..') expected")
    start = None if parts[0] in ("", "..") else _instant(parts[0], text)
    end = None if parts[1] in ("", "..") else _instant(parts[1], text, end=True)
    if start is not None and end is not None and start > end:
        raise RequestError(400, "request.datetime",
                           f"datetime {text!r}: the start is after the end")
    return TimeRange(start, end)


def parse_limit(text: str | None) -> int:
    if text is None or text == "":
        return LIMIT_DEFAULT
    if not (text.isascii() and text.isdigit()) or len(text) > 18:
        raise RequestError(400, "request.limit", f"limit {text[:30]!r}: an integer 1..{LIMIT_MAX} "
                           "expected")
    n = int(text)
    if n < 1:
        raise RequestError(400, "request.limit", f"limit {n}: at least 1")
    return min(n, LIMIT_MAX)


OFFSET_MAX = 1_000_000_000
DB_INT_MAX = 2**62  # numbers (ids, revisions) in requests: past it SQLite overflows


def parse_offset(text: str | None) -> int:
    if text is None or text == "":
        return 0
    n = int(text) if text.isascii() and text.isdigit() and len(text) <= 18 else -1
    if not 0 <= n <= OFFSET_MAX:  # past it the database's integers overflow
        raise RequestError(400, "request.offset", f"offset {text[:30]!r}: an integer 0.."
                           f"{OFFSET_MAX} expected")
    return n


def check_params(request: Request, allowed: Iterable[str]) -> None:
    """400 for a query parameter the API does not define (OGC API - Features, Core)."""
    unknown = sorted(set(request.query_params) - set(allowed))
    if unknown:
        raise RequestError(400, "request.parameter", f"unknown query parameter(s): "
                           f"{', '.join(unknown)}; this endpoint takes "
                           f"{', '.join(sorted(allowed))}", unknown=unknown)


def split_list(text: str | None) -> frozenset[str] | None:
    """A comma-separated filter value (``class=post,cone``), or None when absent."""
    if text is None or text == "":
        return None
    return frozenset(x.strip() for x in text.split(",") if x.strip())


def url_with(request: Request, **changes: Any) -> str:
    """This request's URL with some query parameters replaced (``None`` removes one)."""
    q = dict(request.query_params)
    for k, v in changes.items():
        if v is None:
            q.pop(k, None)
        else:
            q[k] = str(v)
    base = str(request.url.replace(query=""))
    return base + ("?" + urlencode(q) if q else "")


def link(href: str, rel: str, type_: str = GEOJSON, title: str | None = None) -> dict[str, str]:
    d = {"href": href, "rel": rel, "type": type_}
    if title:
        d["title"] = title
    return d


def page_links(request: Request, limit: int, offset: int, returned: int,
               matched: int) -> list[dict[str, str]]:
    links = [link(str(request.url), "self", title="this document")]
    if offset + returned < matched:
        links.append(link(url_with(request, offset=offset + limit, limit=limit), "next",
                          title="next page"))
    if offset > 0:
        links.append(link(url_with(request, offset=max(0, offset - limit), limit=limit),
                          "prev", title="previous page"))
    return links


def now_rfc3339() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds").replace("+00:00", "Z")


def feature_collection(request: Request, features: list[dict[str, Any]], matched: int,
                       limit: int, offset: int) -> dict[str, Any]:
    return {"type": "FeatureCollection", "features": features,
            "links": page_links(request, limit, offset, len(features), matched),
            "timeStamp": now_rfc3339(), "numberMatched": matched,
            "numberReturned": len(features)}


def point(llh: tuple[float, float, float]) -> dict[str, Any]:
    """A GeoJSON Point from (lat, lon, h): coordinates [lon, lat, h]."""
    return {"type": "Point", "coordinates": [llh[1], llh[0], llh[2]]}


def position(llh: tuple[float, float, float] | None) -> dict[str, float] | None:
    return None if llh is None else {"lon": llh[1], "lat": llh[0], "h": llh[2]}
