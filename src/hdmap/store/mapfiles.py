"""HD-map files in and out: Shapefile, GeoPackage and GeoJSON through pyogrio (GDAL), with a
class-mapping config, and Lanelet2 OSM maps whose traffic lights and traffic signs become
point objects. Positions come out as WGS84 lat, lon (deg) and height (m; 0 where the file
has none); other coordinate systems are transformed with pyproj."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyogrio
import shapely
from pyproj import CRS, Transformer

from hdmap.mapping.types import CLASSES, MapObject, phone_made

Progress = Callable[[int, int], None]
CHUNK = 20_000
LANELET2_DEFAULT = {"traffic_light": "traffic_light", "traffic_sign": "landmark"}


@dataclass(frozen=True, slots=True)
class ClassMap:
    """How a file's features become our classes: the attribute holding the source class
    (``class_field``), a mapping of its values (our class names map to themselves), the attribute
    holding the id (``id_field``; a generated id when absent), and a class for unmapped values
    (``default``; None skips them, counted)."""

    class_field: str = "class"
    mapping: dict[str, str] = field(default_factory=dict)
    id_field: str | None = "id"
    default: str | None = None

    @staticmethod
    def load(path: Path) -> ClassMap:
        """From JSON: ``{"class_field": ..., "mapping": {...}, "id_field": ...,
        "default": ...}``."""
        doc = json.loads(path.read_text())
        cm = ClassMap(doc.get("class_field", "class"), dict(doc.get("mapping", {})),
                      doc.get("id_field", "id"), doc.get("default"))
        wanted = set(cm.mapping.values()) | ({cm.default} if cm.default else set())
        bad = sorted(wanted - set(CLASSES))
        if bad:
            raise ValueError(f"{path}: {bad} are not classes; use one of {', '.join(CLASSES)}")
        return cm

    def classify(self, value: object) -> str | None:
        v = "" if value is None else str(value)
        if v in self.mapping:
            return self.mapping[v]
        return v if v in CLASSES else self.default


@dataclass(slots=True)
class ImportStats:
    read: int = 0
    imported: int = 0
    skipped_class: dict[str, int] = field(default_factory=dict)
    skipped_geometry: int = 0


def count_features(path: Path, layer: str | None = None) -> int:
    return int(pyogrio.read_info(path, layer=layer)["features"])


def read_features(path: Path, class_map: ClassMap | None = None, layer: str | None = None,
                  stats: ImportStats | None = None, progress: Progress | None = None,
                  ) -> Iterator[tuple[MapObject, dict[str, Any]]]:
    """Point objects (non-point geometries by their centroid) and their other attributes,
    read in chunks so a large file never sits in memory at once."""
    cm = class_map or ClassMap()
    st = stats if stats is not None else ImportStats()
    total = count_features(path, layer)
    info = pyogrio.read_info(path, layer=layer)
    to_wgs84 = _transformer(info.get("crs"))
    names = list(info["fields"])
    if cm.class_field not in names:
        raise ValueError(f"{path} has no attribute {cm.class_field!r} to classify features by "
                         f"(it has {', '.join(names) or 'none'}); pass the class field")
    for start in range(0, total, CHUNK):
        _, _, geoms, values = pyogrio.raw.read(path, layer=layer, skip_features=start,
                                               max_features=CHUNK)
        cols = dict(zip(names, values, strict=True))
        for k, wkb in enumerate(geoms):
            st.read += 1
            raw = cols[cm.class_field][k]
            cls = cm.classify(raw)
            if cls is None:
                st.skipped_class[str(raw)] = st.skipped_class.get(str(raw), 0) + 1
                continue
            geom = shapely.from_wkb(wkb) if wkb is not None else None
            if geom is None or geom.is_empty:
                st.skipped_geometry += 1
                continue
            p = geom if geom.geom_type == "Point" else geom.centroid
            x, y = float(p.x), float(p.y)
            z = float(p.z) if p.has_z else 0.0
            if to_wgs84 is not None:
                x, y, z = to_wgs84.transform(x, y, z)
            oid = str(cols[cm.id_field][k]) if cm.id_field and cm.id_field in cols else \
                f"{path.stem}-{start + k}"
            attrs = {n: _plain(cols[n][k]) for n in names if n not in (cm.class_field, cm.id_field)}
            st.imported += 1
            yield MapObject(oid, cls, (y, x, z)), attrs
        if progress:
            progress(min(start + CHUNK, total), total)


def _transformer(crs: str | None) -> Transformer | None:
    if not crs:
        return None
    src = CRS.from_user_input(crs)
    if src.to_epsg() in (4326, 4979):
        return None
    return Transformer.from_crs(src, CRS.from_epsg(4979), always_xy=True)


def _plain(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return [_plain(x) for x in v.tolist()]
    if isinstance(v, bytes):
        return v.decode(errors="replace")
    return v


def read_lanelet2(path: Path, mapping: dict[str, str] | None = None,
                  ) -> Iterator[tuple[MapObject, dict[str, Any]]]:
    """Traffic lights and traffic signs of a Lanelet2 OSM map as points: the mean of each
    way's nodes (projected with UTM at the map's first node, then back to WGS84)."""
    import lanelet2
    from lanelet2.io import Origin
    from lanelet2.projection import UtmProjector

    cls_of = mapping or LANELET2_DEFAULT
    lat0, lon0 = _first_node(path)
    proj = UtmProjector(Origin(lat0, lon0))
    lmap, _problems = lanelet2.io.loadRobust(str(path), proj)
    for ls in lmap.lineStringLayer:
        attrs = {k: str(v) for k, v in ls.attributes.items()}
        cls = cls_of.get(attrs.get("type", ""))
        if cls is None or len(ls) == 0:
            continue
        x = float(np.mean([p.x for p in ls]))
        y = float(np.mean([p.y for p in ls]))
        z = float(np.mean([p.z for p in ls]))
        g = proj.reverse(lanelet2.core.BasicPoint3d(x, y, z))
        yield MapObject(f"lanelet2-{ls.id}", cls, (float(g.lat), float(g.lon), float(g.ele))), {
            "lanelet2_" + k: v for k, v in attrs.items()}


def _first_node(path: Path) -> tuple[float, float]:
    for _, el in ET.iterparse(path, events=("end",)):
        if el.tag == "node":
            return float(el.attrib["lat"]), float(el.attrib["lon"])
    raise ValueError(f"{path} has no OSM nodes")


def is_lanelet2(path: Path) -> bool:
    return path.suffix.lower() == ".osm"


FORMATS = {"geojson": ("GeoJSON", ".geojson"), "shp": ("ESRI Shapefile", ".shp"),
           "gpkg": ("GPKG", ".gpkg")}


def write_objects(objects: list[MapObject], out: Path, fmt: str) -> int:
    """Points (lon, lat, height) with id, class, status, support, misses, source."""
    driver, _ = FORMATS[fmt]
    geoms = np.array([shapely.to_wkb(shapely.Point(o.llh[1], o.llh[0], o.llh[2]))
                      for o in objects], dtype=object)
    fields = ["id", "class", "status", "support", "misses", "source"]
    data = [np.array([o.object_id for o in objects], dtype=object),
            np.array([o.cls for o in objects], dtype=object),
            np.array([o.status for o in objects], dtype=object),
            np.array([o.support for o in objects], dtype=np.int64),
            np.array([o.misses for o in objects], dtype=np.int64),
            np.array(["phone" if phone_made(o.object_id) else "survey"
                      for o in objects], dtype=object)]
    pyogrio.raw.write(out, geoms, data, fields, driver=driver, crs="EPSG:4326",
                      geometry_type="Point Z")
    return len(objects)
