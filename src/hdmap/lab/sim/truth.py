"""Reading a simulation back: the world (rebuilt from its spec and checked against the truth
files), the HD map before, and each session's true camera for the oracle."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from hdmap.bundle.csvtable import read_table
from hdmap.lab.sim.oracle import CameraTruth
from hdmap.lab.sim.world import World, WorldSpec, build_world
from hdmap.mapping.types import MapObject


def load_world(out: Path) -> World:
    doc = json.loads((out / "truth" / "world.json").read_text())
    world = build_world(WorldSpec(**doc["spec"]))
    before = {f["id"] for f in load_geojson(out / "truth" / "hdmap_before.geojson")}
    if before != {lm.object_id for lm in world.before}:
        raise ValueError(f"{out}/truth does not match the world its spec builds (another "
                         "hdmap version wrote it?); simulate again")
    return world


def load_geojson(path: Path) -> list[dict[str, Any]]:
    feats: list[dict[str, Any]] = json.loads(path.read_text())["features"]
    return feats


def map_objects(path: Path) -> list[MapObject]:
    """GeoJSON points (lon, lat, height) with ``id`` and ``class`` -> map objects."""
    out = []
    for f in load_geojson(path):
        lon, lat, h = f["geometry"]["coordinates"][:3]
        out.append(MapObject(str(f["properties"]["id"]), str(f["properties"]["class"]),
                             (float(lat), float(lon), float(h))))
    return out


def load_cameras(out: Path) -> dict[str, CameraTruth]:
    cams: dict[str, CameraTruth] = {}
    for meta in sorted((out / "truth" / "sessions").glob("*.json")):
        doc = json.loads(meta.read_text())
        sid = doc["session_id"]
        path = meta.with_name(f"{sid}_camera.csv")
        names = tuple(f"r{i}{j}" for i in range(3) for j in range(3))
        t = read_table(path.read_bytes(), path.name, ("e_m", "n_m", "u_m", *names))
        enu = np.column_stack([t.columns["e_m"], t.columns["n_m"], t.columns["u_m"]])
        R = np.stack([t.columns[f"r{i}{j}"] for i in range(3) for j in range(3)],
                     axis=1).reshape(-1, 3, 3)
        cams[sid] = CameraTruth(t.t_ns, enu, R, np.array(doc["K"]), int(doc["width"]),
                                int(doc["height"]), int(doc.get("clock_offset_ns", 0)))
    return cams
