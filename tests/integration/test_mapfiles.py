"""Map import and export: Lanelet2 (the real example map), GeoJSON, GeoPackage, Shapefile,
class mapping, coordinate systems, and the CLI against SQLite and PostGIS."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pyogrio
import pytest
import shapely
from pyproj import Transformer
from typer.testing import CliRunner

from hdmap.cli import app
from hdmap.geo.geodesy import enu_from_geodetic
from hdmap.store.mapfiles import ClassMap, read_features, read_lanelet2, write_objects
from hdmap.store.open import open_store
from tests.integration import scene


def _osm_ways(path: Path) -> dict[str, tuple[str, np.ndarray]]:
    """Independent parse: way id -> (type, (n, 2) lat/lon of its nodes)."""
    root = ET.parse(path).getroot()
    nodes = {n.attrib["id"]: (float(n.attrib["lat"]), float(n.attrib["lon"]))
             for n in root.iter("node")}
    out = {}
    for w in root.iter("way"):
        tags = {t.attrib["k"]: t.attrib["v"] for t in w.iter("tag")}
        if tags.get("type") in ("traffic_light", "traffic_sign"):
            out[w.attrib["id"]] = (tags["type"], np.array([nodes[nd.attrib["ref"]]
                                                           for nd in w.iter("nd")]))
    return out


def test_lanelet2_example_one_point_per_light_and_sign(real_data: Path) -> None:
    path = real_data / "lanelet2" / "mapping_example.osm"
    ways = _osm_ways(path)
    got = {o.object_id.removeprefix("lanelet2-"): (o, a) for o, a in read_lanelet2(path)}
    assert set(got) == set(ways)
    assert sum(t == "traffic_light" for t, _ in ways.values()) == 10
    assert sum(t == "traffic_sign" for t, _ in ways.values()) == 11
    for wid, (kind, pts) in ways.items():
        o, attrs = got[wid]
        assert o.cls == ("traffic_light" if kind == "traffic_light" else "landmark")
        assert attrs["lanelet2_type"] == kind
        d = enu_from_geodetic(np.column_stack([pts, np.zeros(len(pts))]),
                              np.array([o.llh[0], o.llh[1], 0.0]))[:, :2]
        assert np.linalg.norm(d, axis=1).max() <= 0.5  # within 0.5 m of the way's nodes
        assert np.linalg.norm(d.mean(axis=0)) < 0.01  # at their mean


@pytest.mark.parametrize("fmt", ["geojson", "gpkg", "shp"])
def test_round_trip_through_each_format(tmp_path: Path, fmt: str) -> None:
    objs = scene.survey()
    out = tmp_path / f"map.{fmt}"
    assert write_objects(objs, out, fmt) == len(objs)
    back = [o for o, _ in read_features(out)]
    assert [o.object_id for o in back] == [o.object_id for o in objs]
    for a, b in zip(objs, back, strict=True):
        assert a.cls == b.cls
        assert np.allclose(a.llh, b.llh, atol=1e-9)


def test_class_mapping_and_projected_crs(tmp_path: Path) -> None:
    """A surveyor's shapefile in UTM 11N with its own class names."""
    to_utm = Transformer.from_crs("EPSG:4326", "EPSG:32611", always_xy=True)
    lat, lon = 51.0466, -114.0719
    x, y = to_utm.transform(lon, lat)
    geoms = np.array([shapely.to_wkb(shapely.Point(x + 10 * i, y)) for i in range(3)],
                     dtype=object)
    kinds = np.array(["FIRE_HYDRANT", "BOLLARD", "TREE"], dtype=object)
    ids = np.array(["h1", "b1", "t1"], dtype=object)
    path = tmp_path / "survey.shp"
    pyogrio.raw.write(path, geoms, [ids, kinds], ["asset_id", "kind"],
                      driver="ESRI Shapefile", crs="EPSG:32611", geometry_type="Point")
    cmap = tmp_path / "classes.json"
    cmap.write_text(json.dumps({"class_field": "kind", "id_field": "asset_id",
                                "mapping": {"FIRE_HYDRANT": "hydrant", "BOLLARD": "post"}}))
    got = [o for o, _ in read_features(path, ClassMap.load(cmap))]
    assert [(o.object_id, o.cls) for o in got] == [("h1", "hydrant"), ("b1", "post")]
    assert got[0].llh[0] == pytest.approx(lat, abs=1e-7)
    assert got[0].llh[1] == pytest.approx(lon, abs=1e-7)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"mapping": {"X": "tree"}}))
    with pytest.raises(ValueError, match="not classes"):
        ClassMap.load(bad)


@pytest.mark.parametrize("backend", ["sqlite", "postgis"])
def test_cli_import_export(tmp_path: Path, backend: str, real_data: Path,
                           request: pytest.FixtureRequest) -> None:
    if backend == "sqlite":
        url = str(tmp_path / "map.sqlite")
    else:
        from tests.integration.conftest import empty_pg

        url = request.getfixturevalue("pg_url")
        empty_pg(url)
    runner = CliRunner()
    src = tmp_path / "before.geojson"
    write_objects(scene.survey(), src, "geojson")
    r = runner.invoke(app, ["db", "upgrade", "--map", url])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["map", "import", str(src), "--map", url])
    assert r.exit_code == 0 and "imported 40 objects" in r.output, r.output
    r = runner.invoke(app, ["map", "import", str(real_data / "lanelet2" /
                                                 "mapping_example.osm"), "--map", url])
    assert r.exit_code == 0 and "imported 21 objects" in r.output, r.output
    again = runner.invoke(app, ["map", "import", str(src), "--map", url])
    assert again.exit_code == 1 and "nothing was imported" in again.output
    assert open_store(url).count() == 61
    for fmt, name in (("geojson", "out.geojson"), ("shp", "out.shp")):
        r = runner.invoke(app, ["map", "export", "--map", url, "--format", fmt,
                                str(tmp_path / name)])
        assert r.exit_code == 0, r.output
        assert len(list(read_features(tmp_path / name))) == 61
