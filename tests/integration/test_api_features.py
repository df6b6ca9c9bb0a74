"""The analysts' API against a real ``hdmap serve`` (uvicorn) process on loopback over PostGIS:
OGC API - Features (landing, conformance, collections, items with bbox / datetime / limit /
paging, single items), read by httpx, by owslib and by GDAL's OAPIF driver; diffs between
revisions as GeoJSON and GeoPackage; the history routes; auth on every route."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any

import httpx
import pytest

from hdmap.mapping.history import ACTIONS, ChangeFilter
from tests.integration import history_scene, scene
from tests.integration.api_server import Server, serve

GEOJSON = "application/geo+json"


@pytest.fixture(scope="module")
def server(pg_url: str) -> Iterator[Server]:
    with serve(pg_url) as s:
        yield s


def _all_pages(s: Server, path: str, limit: int, **params: Any) -> tuple[list[Any], set[int]]:
    """Follow ``rel=next`` links from the first page; the features and numberMatched seen."""
    doc = s.json(path, limit=limit, **params)
    feats, matched = list(doc["features"]), {doc["numberMatched"]}
    while nxt := [lk["href"] for lk in doc["links"] if lk["rel"] == "next"]:
        r = httpx.get(nxt[0], headers={"Authorization": f"Bearer {s.keys['analyst']}"})
        doc = r.json()
        assert doc["numberReturned"] == len(doc["features"]) <= limit
        feats += doc["features"]
        matched.add(doc["numberMatched"])
    return feats, matched


# -- OGC API - Features, Core

def test_landing_conformance_and_collections(server: Server) -> None:
    landing = server.json("/v1/")
    rels = {lk["rel"]: lk for lk in landing["links"]}
    assert {"self", "service-desc", "conformance", "data"} <= set(rels)
    api = httpx.get(rels["service-desc"]["href"], timeout=30).json()
    # each collection's items path is documented with its own parameters (issue 29)
    assert api["openapi"].startswith("3.") and all(
        f"/v1/collections/{c}/items" in api["paths"] for c in ("objects", "changes", "sessions"))
    conf = server.json("/v1/conformance")["conformsTo"]
    for c in ("core", "geojson", "oas30"):
        assert f"http://www.opengis.net/spec/ogcapi-features-1/1.0/conf/{c}" in conf
    cols = server.json("/v1/collections")["collections"]
    assert [c["id"] for c in cols] == ["objects", "changes", "sessions"]
    for c in cols:
        one = server.json(f"/v1/collections/{c['id']}")
        items = [lk for lk in one["links"] if lk["rel"] == "items"]
        assert items and items[0]["type"] == GEOJSON
    r = server.get("/v1/collections/nope")
    assert r.status_code == 404 and r.headers["content-type"] == "application/problem+json"
    assert r.json()["code"] == "features.no_collection"


def test_changes_are_exactly_the_engines_adds_deletes_and_moves(server: Server) -> None:
    r = server.get("/v1/collections/changes/items", limit=10000)
    assert r.status_code == 200 and r.headers["content-type"] == GEOJSON
    doc = r.json()
    assert doc["type"] == "FeatureCollection" and doc["numberMatched"] == doc["numberReturned"]
    datetime.fromisoformat(doc["timeStamp"])
    got = {(f["properties"]["revision"], f["properties"]["object_id"],
            f["properties"]["action"]) for f in doc["features"]}
    expect = {(i, o.object_id, "add") for i, d in enumerate(server.diffs, 1) for o in d.adds}
    expect |= {(i, oid, "delete") for i, d in enumerate(server.diffs, 1) for oid in d.deletes}
    assert got == expect | {(1, history_scene.MOVED, "move")}
    adds = {o.object_id: o for d in server.diffs for o in d.adds}
    revs = {r.revision: r for r in server.store.revisions()}
    for f in doc["features"]:
        p = f["properties"]
        assert p["review_state"] == ("auto_applied" if p["action"] == "add" else "pending")
        assert isinstance(p["proposal_id"], int)
        assert p["session_id"] == revs[p["revision"]].session_id
        assert set(p["evidence"]) == {"sessions", "support", "misses", "first_seen",
                                      "last_seen", "confidence"}
        lon, lat, h = f["geometry"]["coordinates"]
        at = p["after"] or p["before"]
        assert (lon, lat, h) == (at["lon"], at["lat"], at["h"])
        if p["action"] == "add":
            o = adds[p["object_id"]]
            assert p["before"] is None and (lat, lon) == pytest.approx(o.llh[:2], abs=1e-12)
            assert p["evidence"]["sessions"] == sorted(o.seen_by)
            assert p["evidence"]["support"] == o.support and p["class"] == o.cls
        if p["action"] == "delete":
            assert p["after"] is None and p["evidence"]["misses"] > 3
    for f in doc["features"][:3]:
        one = server.json(f"/v1/collections/changes/items/{f['id']}")
        assert {k: one[k] for k in ("id", "geometry", "properties")} == {
            k: f[k] for k in ("id", "geometry", "properties")}


def test_paging_follows_next_links_to_the_whole_collection(server: Server) -> None:
    full = server.json("/v1/collections/changes/items", limit=10000, action=",".join(ACTIONS))
    assert full["numberMatched"] == server.store.changes(
        ChangeFilter(actions=frozenset(ACTIONS)))[1] > 100
    feats, matched = _all_pages(server, "/v1/collections/changes/items", 37,
                                action=",".join(ACTIONS))
    assert [f["id"] for f in feats] == [f["id"] for f in full["features"]]
    assert matched == {full["numberMatched"]}
    first = server.json("/v1/collections/changes/items", action=",".join(ACTIONS))
    assert first["numberReturned"] == 10  # the default limit
    assert not [lk for lk in first["links"] if lk["rel"] == "prev"]
    last = server.json("/v1/collections/changes/items", offset=full["numberMatched"])
    assert last["features"] == [] and not [lk for lk in last["links"] if lk["rel"] == "next"]
    big = server.get("/v1/collections/objects/items", limit=50000)  # clamped, not an error
    assert big.status_code == 200 and big.json()["numberReturned"] == 41
    for bad in ({"limit": 0}, {"limit": "x"}, {"offset": -1}, {"nope": 1}, {"f": "html"}):
        r = server.get("/v1/collections/objects/items", **bad)
        assert r.status_code == 400 and r.headers["content-type"] == "application/problem+json"


def test_bbox_selects_by_position_in_crs84(server: Server) -> None:
    lo, hi = scene.llh(140, -5), scene.llh(170, 6)  # the cone only, among changes
    bbox = f"{lo[1]},{lo[0]},{hi[1]},{hi[0]}"
    doc = server.json("/v1/collections/changes/items", bbox=bbox)
    assert [f["properties"]["action"] for f in doc["features"]] == ["add"]
    assert doc["features"][0]["properties"]["class"] == "cone"
    assert server.json("/v1/collections/changes/items", bbox=f"{lo[1]},{lo[0]},0,{hi[1]},"
                       f"{hi[0]},10")["numberMatched"] == 0  # heights 0-10 m: it is at 1049
    assert server.json("/v1/collections/changes/items", bbox=f"{lo[1]},{lo[0]},1000,{hi[1]},"
                       f"{hi[0]},1100")["numberMatched"] == 1
    lo, hi = scene.llh(45, -20), scene.llh(125, 20)
    objs = server.json("/v1/collections/objects/items", bbox=f"{lo[1]},{lo[0]},{hi[1]},{hi[0]}",
                       limit=100)
    assert sorted(f["id"] for f in objs["features"]) == [f"post-{i:02d}" for i in range(5, 13)]
    swapped = server.get("/v1/collections/objects/items", bbox=f"{lo[0]},{lo[1]},{hi[0]},{hi[1]}")
    assert swapped.status_code == 400  # lat-first is out of range: CRS84 is lon-first
    assert swapped.json()["code"] == "request.bbox"


def test_datetime_selects_by_the_time_a_revision_was_applied(server: Server) -> None:
    revs = server.store.revisions()
    every = ",".join(ACTIONS)

    def n(dt: str) -> int:
        return int(server.json("/v1/collections/changes/items", datetime=dt, action=every,
                               limit=1)["numberMatched"])

    per_rev = [server.store.changes(ChangeFilter(actions=frozenset(ACTIONS), rev_min=r.revision,
                                                 rev_max=r.revision))[1] for r in revs]
    assert n(_exact(revs[2].applied_ns)) == per_rev[2]  # an instant
    assert n(f"../{_exact(revs[2].applied_ns)}") == sum(per_rev[:3])
    assert n(f"{_exact(revs[5].applied_ns)}/..") == sum(per_rev[5:])
    assert n(f"{_exact(revs[1].applied_ns)}/{_exact(revs[3].applied_ns)}") == sum(per_rev[1:4])
    assert n("2000-01-01T00:00:00Z/2000-01-02T00:00:00Z") == 0
    east = datetime.fromtimestamp(revs[2].applied_ns // 1000 / 1e6, timezone(timedelta(hours=2)))
    assert n(east.isoformat(timespec="microseconds")) == per_rev[2]  # +02:00, the same instant
    for bad in ("2026-12-12T10:00:00", "soon", "../.."):
        r = server.get("/v1/collections/changes/items", datetime=bad)
        assert r.status_code == 400 and r.json()["code"] == "request.datetime"
    # objects: the first-to-last-seen span (the scene's sightings are at t = 1000..1007 ns)
    seen = server.json("/v1/collections/objects/items", datetime="1970-01-01T00:00:00Z/"
                       "1970-01-01T00:00:00.000001Z", limit=100)
    assert seen["numberMatched"] == sum(1 for o in server.store.all_objects()
                                        if o.first_seen_ns is not None)


def _exact(t_ns: int) -> str:
    from hdmap.api.ogc import rfc3339

    out = rfc3339(t_ns)
    assert out is not None
    return out


def test_filters_and_single_items(server: Server) -> None:
    def ids(**q: Any) -> list[str]:
        return [f["properties"]["object_id"] for f in
                server.json("/v1/collections/changes/items", limit=1000, **q)["features"]]

    assert sorted(ids(action="delete")) == sorted(scene.REMOVED)
    assert ids(**{"class": "cone"}) == [o.object_id for d in server.diffs for o in d.adds]
    assert ids(revision="1") == [history_scene.MOVED]
    assert sorted(ids(revision="2..8")) == sorted(ids(action="add,delete"))
    assert ids(session=history_scene.sessions()[0].session_id) == [history_scene.MOVED]
    assert sorted(ids(review_state="pending")) == sorted([*scene.REMOVED, history_scene.MOVED])
    assert ids(review_state="auto_applied") == ids(action="add")
    assert server.get("/v1/collections/changes/items", action="explode").status_code == 400
    obj = server.json("/v1/collections/objects/items/post-03")
    # the engine deleted it; its delete proposal is pending, so the map as reviewed keeps it
    assert obj["properties"]["engine_status"] == "deleted"
    assert obj["properties"]["review_state"] == "pending"
    assert obj["properties"]["status"] == "active" and obj["properties"]["source"] == "survey"
    assert obj["geometry"]["type"] == "Point"
    for path in ("/v1/collections/objects/items/nope", "/v1/collections/changes/items/0",
                 "/v1/collections/changes/items/abc", "/v1/collections/sessions/items/x"):
        r = server.get(path)
        assert r.status_code == 404 and r.json()["code"] == "features.not_found"


def test_sessions_collection_serves_the_trajectories(server: Server) -> None:
    doc = server.json("/v1/collections/sessions/items")
    by_id = {f["id"]: f for f in doc["features"]}
    assert set(by_id) == {"drive-1", "drive-2"}
    d1 = by_id["drive-1"]
    assert d1["geometry"]["type"] == "LineString" and len(d1["geometry"]["coordinates"]) == 8
    assert d1["properties"]["job_state"] == "succeeded" and d1["properties"]["device_id"] == "dev-a"
    assert d1["properties"]["start"] == "2001-09-09T01:46:40Z"
    lo, hi = scene.llh(-10, -10), scene.llh(10, 10)
    near = server.json("/v1/collections/sessions/items", bbox=f"{lo[1]},{lo[0]},{hi[1]},{hi[0]}")
    assert [f["id"] for f in near["features"]] == ["drive-1"]
    late = server.json("/v1/collections/sessions/items", datetime="2030-01-01T00:00:00Z/..")
    assert [f["id"] for f in late["features"]] == ["drive-2"]
    assert server.json("/v1/collections/sessions/items/drive-2")["properties"]["job_id"] is None


def test_owslib_reads_every_collection(server: Server) -> None:
    from owslib.ogcapi.features import Features

    api = Features(server.base + "/v1/", headers={"Authorization":
                                                   f"Bearer {server.keys['analyst']}"})
    assert {"objects", "changes", "sessions"} <= {c["id"] for c in api.collections()[
        "collections"]}
    assert any(c.endswith("/conf/geojson") for c in api.conformance()["conformsTo"])
    ch = api.collection_items("changes", limit=2)
    assert ch["numberMatched"] == 4 and ch["numberReturned"] == 2
    lo, hi = scene.llh(140, -5), scene.llh(170, 6)
    cone = api.collection_items("changes", bbox=[lo[1], lo[0], hi[1], hi[0]])
    assert [f["properties"]["class"] for f in cone["features"]] == ["cone"]
    objs = api.collection_items("objects", limit=100)
    assert objs["numberMatched"] == 41
    assert api.collection_items("sessions")["numberMatched"] == 2
    assert api.collection_item("objects", "post-03")["id"] == "post-03"


def test_gdal_oapif_driver_reads_every_collection(server: Server, tmp_path: Path) -> None:
    """GDAL's OAPIF driver (ogrinfo, QGIS's GDAL provider) with the key in a header file:
    this GDAL sends its own headers to OAPIF servers, so GDAL_HTTP_HEADERS is not used;
    GDAL_HTTP_HEADER_FILE is."""
    import pyogrio

    header = tmp_path / "headers.txt"
    header.write_text(f"Authorization: Bearer {server.keys['analyst']}\n")
    pyogrio.set_gdal_config_options({"GDAL_HTTP_HEADER_FILE": str(header)})
    try:
        src = f"OAPIF:{server.base}/v1/"
        layers = {str(name) for name, _ in pyogrio.list_layers(src)}
        assert {"objects", "changes", "sessions"} <= layers
        counts = {}
        for layer in ("objects", "changes", "sessions"):
            meta, _, geoms, _ = pyogrio.raw.read(src, layer=layer)
            counts[layer] = len(geoms)
            assert "class" in meta["fields"] or layer == "sessions"
        assert counts == {"objects": 41, "changes": 4, "sessions": 2}
        lo, hi = scene.llh(45, -20), scene.llh(125, 20)
        _, _, geoms, _ = pyogrio.raw.read(src, layer="objects",
                                          bbox=(lo[1], lo[0], hi[1], hi[0]))
        assert len(geoms) == 8
    finally:
        pyogrio.set_gdal_config_options({"GDAL_HTTP_HEADER_FILE": None})


# -- diffs and history

def test_diff_between_revisions_equals_the_engines_changes(server: Server) -> None:
    for a, b in ((0, 8), (1, 3), (3, 8), (4, 8)):
        doc = server.json("/v1/diff", **{"from": a, "to": b})
        got = {(f["id"], f["properties"]["action"]) for f in doc["features"]}
        expect = {(o.object_id, "create") for d in server.diffs[a:b] for o in d.adds}
        expect |= {(oid, "delete") for d in server.diffs[a:b] for oid in d.deletes}
        if a == 0:
            expect.add((history_scene.MOVED, "modify"))
        assert got == expect, (a, b)
        assert doc["from_revision"] == a and doc["to_revision"] == b
    revs = server.store.revisions()
    by_time = server.json("/v1/diff", **{"from": _exact(revs[0].applied_ns),
                                         "to": _exact(revs[-1].applied_ns)})
    assert {f["id"] for f in by_time["features"]} == {
        f["id"] for f in server.json("/v1/diff", **{"from": 1, "to": 8})["features"]}
    lo, hi = scene.llh(-5, -20), scene.llh(35, 20)
    near = server.json("/v1/diff", bbox=f"{lo[1]},{lo[0]},{hi[1]},{hi[0]}")
    assert [f["id"] for f in near["features"]] == ["post-03"]
    assert server.get("/v1/diff", **{"from": 5, "to": 2}).status_code == 400



@pytest.mark.parametrize("bbox", ["a,b,c,d", "NaN,51,-114,52", "1,2,3", "10,51,-10,52",
                                  "-114,52,-113,51", "inf,1,2,3", "1,2,3,4,5"])
@pytest.mark.parametrize("span", [{}, {"from": 3, "to": 3}, {"from": 0, "to": 0}])
def test_diff_checks_bbox_as_items_does(server: Server, bbox: str, span: dict[str, int]) -> None:
    """An empty range (from = to) checked its bbox before either (200 for ``a,b,c,d``)."""
    for path in ("/v1/diff", "/v1/collections/changes/items"):
        params = {**span, "bbox": bbox} if path == "/v1/diff" else {"bbox": bbox}
        r = server.get(path, **params)
        assert r.status_code == 400, (path, params, r.status_code, r.text[:200])
        assert r.json()["code"] == "request.bbox"

def test_diff_downloads_as_geojson_and_geopackage(server: Server, tmp_path: Path) -> None:
    import pyogrio

    r = server.get("/v1/diff", f="geojson")
    assert r.status_code == 200 and "attachment" in r.headers["content-disposition"]
    assert len(r.json()["features"]) == 4
    r = server.get("/v1/diff", f="gpkg")
    assert r.status_code == 200 and r.headers["content-type"] == "application/geopackage+sqlite3"
    path = tmp_path / "diff.gpkg"
    path.write_bytes(r.content)
    meta, _, geoms, fields = pyogrio.raw.read(path)
    actions = dict(zip(fields[list(meta["fields"]).index("object_id")],
                       fields[list(meta["fields"]).index("action")], strict=True))
    assert sorted(actions.values()) == ["create", "delete", "delete", "modify"]
    assert meta["crs"] == "EPSG:4326" and len(geoms) == 4


def test_revisions_and_object_history(server: Server) -> None:
    revs = server.json("/v1/revisions")["revisions"]
    assert [r["session_id"] for r in revs] == [e.session_id for e in history_scene.sessions()]
    h = server.json(f"/v1/objects/{history_scene.MOVED}/history")
    acts = [f["properties"]["action"] for f in h["changes"]["features"]]
    assert acts == ["move"] + ["keep"] * 7 and h["object"]["id"] == history_scene.MOVED
    assert [f["properties"]["session_id"] for f in h["changes"]["features"]] == [
        r["session_id"] for r in revs]
    assert server.get("/v1/objects/nope/history").status_code == 404


# -- auth

ROUTES = ("/v1/", "/v1/conformance", "/v1/collections", "/v1/collections/objects",
          "/v1/collections/objects/items", "/v1/collections/changes/items",
          "/v1/collections/sessions/items", "/v1/collections/objects/items/post-01",
          "/v1/diff", "/v1/revisions", "/v1/objects/post-01/history")


@pytest.mark.parametrize("path", ROUTES)
def test_every_route_needs_an_analyst_or_admin_key(server: Server, path: str) -> None:
    r = server.get(path, role=None)
    assert r.status_code == 401 and r.json()["code"] == "auth.missing_key"
    r = server.get(path, role="device")
    assert r.status_code == 403 and r.json()["code"] == "auth.forbidden"
    assert server.get(path, role="admin").status_code == 200
    assert server.get(path, role="analyst").status_code == 200
