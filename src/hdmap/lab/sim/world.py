"""The simulated world: a downtown street grid around 4th Avenue SW, Calgary, with landmarks
of all 12 classes, and the changes between the surveyed HD map (before) and the world (after).

Everything is in one local ENU frame (x east, y north, z up, metres) at ``World.origin_llh``
(WGS84 lat deg, lon deg, ellipsoidal height m); the road surface is z = 0. Every solid is an
axis-aligned box (centre, half-size), which keeps rendering, ray casting and the oracle exact.
Seeded and deterministic.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from hdmap.mapping.types import FLAT_CLASSES

F64 = NDArray[np.float64]

ORIGIN_LLH = (51.0450, -114.0745, 1030.0)  # 6th Ave SW & 4th St SW, road surface
ROAD_HALF_M = 7.0  # four 3.5 m lanes
SIDEWALK_M = 4.0
SETBACK_M = 2.5  # plaza strip between sidewalk and facade
AVENUES = ("6th Ave SW", "5th Ave SW", "4th Ave SW", "3rd Ave SW")  # south to north
STREETS = ("4th St SW", "3rd St SW", "2nd St SW", "1st St SW", "Centre St")  # west to east

# class -> (half-size e, n, u in metres, RGB colour 0-1); stop lines are white solid markings
SHAPES: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "pavement_marking_white_solid": ((0.2, 3.3, 0.01), (0.95, 0.95, 0.92)),
    "traffic_light_pole": ((0.12, 0.12, 3.0), (0.35, 0.37, 0.35)),
    "traffic_light": ((0.2, 0.2, 0.5), (0.1, 0.1, 0.1)),
    "pedestrian_bridge": ((11.0, 1.6, 1.4), (0.55, 0.7, 0.75)),
    "manhole": ((0.35, 0.35, 0.012), (0.12, 0.12, 0.13)),
    "dynamic_obstacle": ((2.2, 0.9, 0.75), (0.6, 0.1, 0.1)),
    "hydrant": ((0.16, 0.16, 0.4), (0.85, 0.1, 0.08)),
    "cone": ((0.16, 0.16, 0.36), (1.0, 0.45, 0.0)),
    "post": ((0.07, 0.07, 1.1), (0.9, 0.8, 0.1)),
    "bus_stop_sign": ((0.3, 0.06, 1.3), (0.1, 0.3, 0.8)),
    "barrier": ((1.0, 0.3, 0.42), (0.92, 0.92, 0.85)),
    "landmark": ((0.8, 0.8, 2.2), (0.7, 0.55, 0.3)),
}
CHANGEABLE_REMOVE = ("post", "bus_stop_sign", "hydrant", "barrier", "cone")
CHANGEABLE_ADD = ("cone", "barrier", "post")
MIN_SPACING_M = 8.0  # same-class objects are at least this far apart (horizontally)
# Two solids never share space: a landmark is not placed where its box would come within
# this clearance (m) of another's. Flat ground objects (manholes, markings) may lie under
# others (a car parked over a manhole).
CLEARANCE_M = 0.2


@dataclass(frozen=True, slots=True)
class Box:
    """An axis-aligned solid: ``centre`` and ``half`` (ENU metres), ``rgb`` colour 0-1."""

    centre: tuple[float, float, float]
    half: tuple[float, float, float]
    rgb: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Landmark:
    """A landmark: its map position is the centre of its box (ENU metres)."""

    object_id: str
    cls: str
    box: Box


@dataclass(frozen=True, slots=True)
class WorldSpec:
    """What to build: grid size, block sizes (metres), how many changes, the seed."""

    n_avenues: int = 3
    n_streets: int = 4
    block_ew_m: float = 150.0  # spacing of the north-south streets
    block_ns_m: float = 90.0  # spacing of the east-west avenues
    n_added: int = 12
    n_removed: int = 10
    seed: int = 0


@dataclass(slots=True)
class World:
    spec: WorldSpec
    origin_llh: tuple[float, float, float]
    street_x: F64  # x of each north-south street centreline
    avenue_y: F64  # y of each east-west avenue centreline
    buildings: list[Box]
    ground: list[Box]  # flat road and sidewalk slabs (half-height 0), drawn first
    before: list[Landmark]  # the surveyed HD map
    after: list[Landmark]  # what is on the street now (incl. dynamic obstacles)
    added: list[str] = field(default_factory=list)
    removed: list[str] = field(default_factory=list)

    def solids(self) -> list[tuple[Box, int]]:
        """Every solid with its index in ``after`` (-1 for buildings and ground)."""
        out = [(b, -1) for b in self.ground] + [(b, -1) for b in self.buildings]
        return out + [(lm.box, i) for i, lm in enumerate(self.after)]

    def extent(self) -> tuple[float, float, float, float]:
        pad = ROAD_HALF_M + SIDEWALK_M
        return (float(self.street_x[0] - pad), float(self.avenue_y[0] - pad),
                float(self.street_x[-1] + pad), float(self.avenue_y[-1] + pad))


def build_world(spec: WorldSpec | None = None) -> World:
    """Deterministic world for ``spec`` (same spec, same world)."""
    spec = spec or WorldSpec()
    rng = np.random.default_rng(spec.seed)
    xs = np.arange(spec.n_streets, dtype=np.float64) * spec.block_ew_m
    ys = np.arange(spec.n_avenues, dtype=np.float64) * spec.block_ns_m
    placer = _Placer(rng, xs, ys)
    _street_furniture(placer)
    base = [lm for lm in placer.items if lm.cls != "dynamic_obstacle"]
    dynamic = [lm for lm in placer.items if lm.cls == "dynamic_obstacle"]
    removable = [lm for lm in base if lm.cls in CHANGEABLE_REMOVE]
    pick = rng.choice(len(removable), size=min(spec.n_removed, len(removable)), replace=False)
    removed = sorted(removable[int(i)].object_id for i in pick)
    added: list[Landmark] = []
    for k in range(spec.n_added):
        cls = CHANGEABLE_ADD[k % len(CHANGEABLE_ADD)]
        lm = placer.roadside(cls, f"new-{cls}-{k:03d}")
        if lm is not None:
            added.append(lm)
    after = [lm for lm in base if lm.object_id not in removed] + added + dynamic
    return World(spec=spec, origin_llh=ORIGIN_LLH, street_x=xs, avenue_y=ys,
                 buildings=_buildings(rng, xs, ys), ground=_ground(xs, ys), before=base,
                 after=after, added=[a.object_id for a in added], removed=removed)


class _Placer:
    """Places landmarks, keeping same-class objects ``MIN_SPACING_M`` apart and every solid
    ``CLEARANCE_M`` clear of the others (:func:`intersects`)."""

    def __init__(self, rng: np.random.Generator, xs: F64, ys: F64) -> None:
        self.rng, self.xs, self.ys = rng, xs, ys
        self.items: list[Landmark] = []
        self.count: dict[str, int] = {}

    def put(self, cls: str, e: float, n: float, z_base: float = 0.0,
            object_id: str | None = None) -> Landmark | None:
        half, rgb = SHAPES[cls]
        centre = (round(e, 3), round(n, 3), round(z_base + half[2], 3))
        for other in self.items:
            if other.cls == cls and np.hypot(other.box.centre[0] - e,
                                             other.box.centre[1] - n) < MIN_SPACING_M:
                return None
            if cls not in FLAT_CLASSES and other.cls not in FLAT_CLASSES and intersects(
                    Box(centre, half, rgb), other.box, CLEARANCE_M):
                return None
        k = self.count.get(cls, 0)
        self.count[cls] = k + 1
        oid = object_id or f"{cls}-{k:03d}"
        lm = Landmark(oid, cls, Box(centre, half, rgb))
        self.items.append(lm)
        return lm

    def segments(self) -> list[tuple[str, float, float, float]]:
        """Road segments between intersections: (axis, fixed coordinate, start, end)."""
        out = [("ew", float(y), float(a), float(b)) for y in self.ys
               for a, b in zip(self.xs[:-1], self.xs[1:], strict=True)]
        return out + [("ns", float(x), float(a), float(b)) for x in self.xs
                      for a, b in zip(self.ys[:-1], self.ys[1:], strict=True)]

    def roadside(self, cls: str, object_id: str, tries: int = 200) -> Landmark | None:
        """A point on a sidewalk edge (or the curb lane for cones and barriers)."""
        segs = self.segments()
        for _ in range(tries):
            axis, c, a, b = segs[int(self.rng.integers(len(segs)))]
            s = float(self.rng.uniform(a + 20, b - 20))
            side = float(self.rng.choice([-1.0, 1.0]))
            off = ROAD_HALF_M - 0.6 if cls in ("cone", "barrier") else ROAD_HALF_M + 0.7
            e, n = (s, c + side * off) if axis == "ew" else (c + side * off, s)
            lm = self.put(cls, e, n, object_id=object_id)
            if lm is not None:
                return lm
        return None


def intersects(a: Box, b: Box, clearance_m: float = 0.0) -> bool:
    """True when boxes ``a`` and ``b`` come closer than ``clearance_m`` on every axis."""
    return all(abs(ca - cb) < ha + hb + clearance_m
               for ca, cb, ha, hb in zip(a.centre, b.centre, a.half, b.half, strict=True))


def _street_furniture(p: _Placer) -> None:
    r = ROAD_HALF_M
    for x in p.xs:
        for y in p.ys:
            for sx in (-1.0, 1.0):
                for sy in (-1.0, 1.0):
                    p.put("traffic_light_pole", x + sx * (r + 0.8), y + sy * (r + 0.8))
                    # the head hangs over the road it controls, 4.6 m up
                    p.put("traffic_light", x + sx * (r - 1.5), y + sy * (r + 0.8), z_base=4.6)
            for dx, dy in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                ex, ny = x + dx * (r + 1.5), y + dy * (r + 1.5)
                if not (p.xs[0] <= ex <= p.xs[-1] and p.ys[0] <= ny <= p.ys[-1]):
                    continue
                # a bar across the right-hand lanes (traffic keeps right)
                if dx:  # approach along an avenue: the bar lies north-south
                    _stop_line(p, ex, y + dx * r / 2, "ns")
                else:
                    _stop_line(p, x - dy * r / 2, ny, "ew")
    for axis, c, a, b in p.segments():
        length = b - a
        for _ in range(2):
            s = float(p.rng.uniform(a + 15, b - 15))
            lane = float(p.rng.choice([-1.75, 1.75, -5.25, 5.25]))
            p.put("manhole", *((s, c + lane) if axis == "ew" else (c + lane, s)))
        for side in (-1.0, 1.0):
            edge = c + side * (r + 0.7)
            for kind, count in (("hydrant", 1), ("post", max(2, int(length // 50)))):
                for _ in range(count):
                    s = float(p.rng.uniform(a + 14, b - 14))
                    p.put(kind, *((s, edge) if axis == "ew" else (edge, s)))
            if p.rng.random() < 0.35:
                s = float(p.rng.uniform(a + 25, b - 25))
                p.put("bus_stop_sign", *((s, edge + side * 1.2) if axis == "ew"
                                         else (edge + side * 1.2, s)))
            if p.rng.random() < 0.5:
                s = float(p.rng.uniform(a + 20, b - 20))
                curb = c + side * (r - 1.0)
                p.put("dynamic_obstacle", *((s, curb) if axis == "ew" else (curb, s)))
        for kind in ("barrier", "cone"):
            if p.rng.random() < 0.4:
                p.roadside(kind, f"{kind}-{p.count.get(kind, 0):03d}")
    _skywalk_and_landmark(p)


def _stop_line(p: _Placer, e: float, n: float, across: str) -> None:
    half, rgb = SHAPES["pavement_marking_white_solid"]
    if across == "ew":  # a bar lying east-west
        half = (half[1], half[0], half[2])
    k = p.count.get("pavement_marking_white_solid", 0)
    p.count["pavement_marking_white_solid"] = k + 1
    p.items.append(Landmark(f"pavement_marking_white_solid-{k:03d}",
                            "pavement_marking_white_solid", Box((e, n, half[2]), half, rgb)))


def _skywalk_and_landmark(p: _Placer) -> None:
    """One +15 skywalk over a north-south street, mid-block; one sculpture in a plaza."""
    x = float(p.xs[len(p.xs) // 2])
    y = float((p.ys[0] + p.ys[1]) / 2)
    p.put("pedestrian_bridge", x, y, z_base=5.2)
    lx = float(p.xs[0] + ROAD_HALF_M + SIDEWALK_M + SETBACK_M / 2 + 12)
    ly = float(p.ys[0] + ROAD_HALF_M + SIDEWALK_M + SETBACK_M / 2)
    p.put("landmark", lx, ly)


def _buildings(rng: np.random.Generator, xs: F64, ys: F64) -> list[Box]:
    inset = ROAD_HALF_M + SIDEWALK_M + SETBACK_M
    out: list[Box] = []
    xb = np.concatenate([[xs[0] - 80.0], xs, [xs[-1] + 80.0]])
    yb = np.concatenate([[ys[0] - 60.0], ys, [ys[-1] + 60.0]])
    for x0, x1 in itertools.pairwise(xb):
        for y0, y1 in itertools.pairwise(yb):
            a, b = x0 + inset, x1 - inset
            cuts = np.sort(rng.uniform(a + 15, b - 15, 1 if b - a < 80 else 2))
            edges = np.concatenate([[a], cuts, [b]])
            for ea, eb in itertools.pairwise(edges):
                h = float(rng.uniform(12, 70))
                g = float(rng.uniform(0.45, 0.8))
                tint = (g, g * float(rng.uniform(0.9, 1.05)), g * float(rng.uniform(0.85, 1.1)))
                out.append(Box(((ea + eb) / 2, (y0 + y1) / 2, h / 2),
                               ((eb - ea) / 2 - 0.5, (y1 - y0) / 2 - inset, h / 2),
                               tuple(min(1.0, c) for c in tint)))  # type: ignore[arg-type]
    return out


def _ground(xs: F64, ys: F64) -> list[Box]:
    """Sidewalk slabs under everything, then the road surfaces (drawn later, on top)."""
    x0, x1 = float(xs[0] - 80), float(xs[-1] + 80)
    y0, y1 = float(ys[0] - 60), float(ys[-1] + 60)
    walk = Box(((x0 + x1) / 2, (y0 + y1) / 2, -0.002), ((x1 - x0) / 2, (y1 - y0) / 2, 0.0),
               (0.62, 0.62, 0.6))
    road = (0.28, 0.28, 0.3)
    out = [walk]
    for y in ys:
        out.append(Box(((x0 + x1) / 2, float(y), -0.001), ((x1 - x0) / 2, ROAD_HALF_M, 0.0), road))
    for x in xs:
        out.append(Box((float(x), (y0 + y1) / 2, -0.001), (ROAD_HALF_M, (y1 - y0) / 2, 0.0), road))
    return out

