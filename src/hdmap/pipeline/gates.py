"""Plausibility gates: does a located detection fit its class?

Three measures per detection, all in metres and all from the frame's own geometry (none
depends on the GNSS height, which phones get wrong by metres):

* **height above the road** of the located point (the box centre's ray at the detection's
  depth): the camera's height above the road minus the NED down component of the located
  point relative to the camera. Traffic light heads hang a few metres up, hydrants and cones
  stand on the ground, manholes and markings lie on the road, bridges pass overhead. A phone's
  pitch is off by a degree or two (more while the car brakes), so the class's height range is
  widened by the horizontal distance from the camera times ``tan(pitch_slack_deg)`` (1.5
  degrees: 0.26 m at 10 m, 1 m at 40 m);
* **size**: the box's width and height in metres at its depth (``w_px * depth_m / fx``,
  ``h_px * depth_m / fy``), widened by ``slack_px`` pixels each way so that a box a few
  pixels off at long range is not judged; a box touching the image border (clipped) is not
  judged too small;
* **distance from the drive path**: horizontal (east-north) distance from the located point
  to the polyline through the session's camera positions.

A detection is dropped at its first failing gate, in the order height, size, path; the counts
say ``"<class>:<reason>"`` with reason ``too_low``, ``too_high``, ``too_narrow``,
``too_wide``, ``too_short``, ``too_tall``, ``off_path`` or ``no_position`` (a non-finite
located point or depth). Classes without limits pass. Pure: numpy in, numpy out.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from hdmap.bundle.model import Session
from hdmap.geo.geodesy import enu_from_geodetic, ned_from_geodetic
from hdmap.ports import Detections, FramePoses

F64 = NDArray[np.float64]
INF = float("inf")


@dataclass(frozen=True, slots=True)
class ClassLimits:
    """What a detection of one class may measure (metres): ``height_m`` of the located point
    above the road, ``width_m`` and ``tall_m`` of the box at its depth (min, max), and
    ``path_m`` the largest horizontal distance from the drive path."""

    height_m: tuple[float, float]
    width_m: tuple[float, float]
    tall_m: tuple[float, float]
    path_m: float


# Defaults, metres; docs/perception.md explains each row. The true objects of the simulator
# (hdmap.lab.sim.world.SHAPES) sit well inside them; so do their real counterparts.
DEFAULT_CLASS_LIMITS: dict[str, ClassLimits] = {
    # on the road surface: the located point is on the road, give or take pose and depth
    "pavement_marking_white_solid": ClassLimits((-1.0, 1.0), (0.1, 20.0), (0.0, 6.0), 30.0),
    "manhole": ClassLimits((-1.0, 1.0), (0.3, 2.5), (0.0, 2.0), 30.0),
    # standing on the ground
    "hydrant": ClassLimits((-0.8, 1.5), (0.1, 1.2), (0.2, 1.8), 50.0),
    "cone": ClassLimits((-0.8, 1.5), (0.1, 1.2), (0.2, 1.8), 50.0),
    "post": ClassLimits((-0.8, 3.0), (0.03, 1.0), (0.4, 5.0), 50.0),
    "barrier": ClassLimits((-0.8, 2.0), (0.2, 15.0), (0.2, 2.5), 50.0),
    "bus_stop_sign": ClassLimits((-0.5, 4.5), (0.1, 2.5), (0.3, 5.0), 50.0),
    "traffic_light_pole": ClassLimits((-0.5, 9.0), (0.04, 3.0), (0.5, 15.0), 50.0),
    "dynamic_obstacle": ClassLimits((-0.8, 4.0), (0.3, 25.0), (0.4, 6.0), 50.0),
    "landmark": ClassLimits((-0.8, 20.0), (0.2, 50.0), (0.3, 50.0), 60.0),
    # up in the air
    "traffic_light": ClassLimits((2.0, 12.0), (0.12, 2.5), (0.2, 3.5), 50.0),
    "pedestrian_bridge": ClassLimits((3.0, 25.0), (2.0, 100.0), (0.5, 30.0), 80.0),
}


@dataclass(frozen=True, slots=True)
class GateLimits:
    """Per-class limits, the pitch slack of the height gate, the pixel slack of the size
    gate, how close to the border a box counts as clipped, and which gates run (``height``,
    ``size``, ``path``)."""

    classes: dict[str, ClassLimits] = field(
        default_factory=lambda: dict(DEFAULT_CLASS_LIMITS))
    pitch_slack_deg: float = 1.5
    slack_px: float = 3.0
    edge_px: float = 1.0
    gates: frozenset[str] = frozenset({"height", "size", "path"})


@dataclass(frozen=True, slots=True)
class GateMeasures:
    """Per detection (N,): height of the located point above the road, box width and height
    at the depth, horizontal distance from the drive path and from its camera (metres), box
    clipped by the image border."""

    height_m: F64
    width_m: F64
    tall_m: F64
    path_m: F64
    clipped: NDArray[np.bool_]
    range_m: F64


def measure(det: Detections, located_llh: F64, camera_llh: F64, K: F64, path_llh: F64,
            camera_height_m: float = 1.4,
            image_wh: tuple[int, int] | None = None, edge_px: float = 1.0) -> GateMeasures:
    """The gates' measures (see the module text). ``camera_llh`` (N, 3) is each detection's
    camera position, ``path_llh`` (F, 3) the session's camera positions in time order (NaN
    rows are skipped), ``K`` (3, 3) the intrinsics, ``image_wh`` the image size (pixels) for
    the clipped test (None: no box counts as clipped)."""
    loc = np.asarray(located_llh, dtype=np.float64).reshape(-1, 3)
    cam = np.asarray(camera_llh, dtype=np.float64).reshape(-1, 3)
    n = len(det)
    if len(loc) != n or len(cam) != n:
        raise ValueError(f"{n} detections but {len(loc)} located points and {len(cam)} "
                         "camera positions")
    ned = ned_from_geodetic(loc, cam) if n else np.empty((0, 3))
    b = np.asarray(det.box_xyxy, dtype=np.float64).reshape(-1, 4)
    depth = np.asarray(det.depth_m, dtype=np.float64)
    width = (b[:, 2] - b[:, 0]) * depth / K[0, 0]
    tall = (b[:, 3] - b[:, 1]) * depth / K[1, 1]
    if image_wh is None:
        clipped = np.zeros(n, dtype=bool)
    else:
        w, h = image_wh
        clipped = (b[:, 0] <= edge_px) | (b[:, 1] <= edge_px) | (b[:, 2] >= w - 1 - edge_px) | (
            b[:, 3] >= h - 1 - edge_px)
    return GateMeasures(camera_height_m - ned[:, 2], width, tall, path_distance(loc, path_llh),
                        clipped, np.hypot(ned[:, 0], ned[:, 1]))


def path_distance(points_llh: F64, path_llh: F64) -> F64:
    """(N,) horizontal distance (m) from each point to the polyline through ``path_llh``
    ((F, 3), time order; non-finite rows skipped); inf without a path, NaN for a non-finite
    point."""
    pts = np.asarray(points_llh, dtype=np.float64).reshape(-1, 3)
    path = np.asarray(path_llh, dtype=np.float64).reshape(-1, 3)
    path = path[np.isfinite(path).all(1)]
    out = np.full(len(pts), np.nan)
    ok = np.isfinite(pts).all(1)
    if not len(path):
        out[ok] = INF
        return out
    if not ok.any():
        return out
    xy = enu_from_geodetic(path, path[0])[:, :2]
    q = enu_from_geodetic(pts[ok], path[0])[:, :2]
    _, i = cKDTree(xy).query(q)
    best = np.linalg.norm(q - xy[i], axis=1)
    for j in (i - 1, i + 1):  # the two segments at the nearest vertex
        valid = (j >= 0) & (j < len(xy))
        jj = np.clip(j, 0, len(xy) - 1)
        a, d = xy[i], xy[jj] - xy[i]
        t = np.clip(np.einsum("ij,ij->i", q - a, d) / np.maximum(
            np.einsum("ij,ij->i", d, d), 1e-12), 0.0, 1.0)
        seg = np.linalg.norm(q - (a + t[:, None] * d), axis=1)
        best = np.where(valid, np.minimum(best, seg), best)
    out[ok] = best
    return out


def gate_detections(det: Detections, located_llh: F64, camera_llh: F64, K: F64,
                    path_llh: F64, limits: GateLimits | None = None,
                    camera_height_m: float = 1.4, image_wh: tuple[int, int] | None = None,
                    ) -> tuple[NDArray[np.bool_], dict[str, int]]:
    """Keep mask (N,) and the counts ``{"<class>:<reason>": n}`` of what was dropped.

    ``located_llh`` (N, 3) the located detections (``hdmap.geo.locate`` of the box centres),
    ``camera_llh`` (N, 3) each one's camera position, ``K`` (3, 3) intrinsics, ``path_llh``
    (F, 3) the session's camera positions, ``camera_height_m`` the camera above the road
    (manifest ``camera.height_m``, else 1.4), ``image_wh`` the image size for the clipped
    test. With an empty path the path gate passes everything."""
    lim = limits or GateLimits()
    m = measure(det, located_llh, camera_llh, K, path_llh, camera_height_m, image_wh,
                lim.edge_px)
    n = len(det)
    reason = np.full(n, "", dtype=object)
    depth = np.asarray(det.depth_m, dtype=np.float64)
    finite = np.isfinite(np.asarray(located_llh, dtype=np.float64).reshape(-1, 3)).all(1) & (
        np.isfinite(depth))
    reason[~finite] = "no_position"
    slack_u = lim.slack_px * depth / K[0, 0]  # metres at each detection's depth
    slack_v = lim.slack_px * depth / K[1, 1]
    slack_h = m.range_m * np.tan(np.radians(lim.pitch_slack_deg))
    judged_path = np.isfinite(m.path_m)  # without a path the path gate cannot judge
    for cls in np.unique(det.cls) if n else ():
        c = lim.classes.get(str(cls))
        if c is None:
            continue
        sel = (det.cls == cls) & finite
        checks: list[tuple[str, str, NDArray[np.bool_]]] = [
            ("height", "too_low", m.height_m + slack_h < c.height_m[0]),
            ("height", "too_high", m.height_m - slack_h > c.height_m[1]),
            ("size", "too_narrow", ~m.clipped & (m.width_m + slack_u < c.width_m[0])),
            ("size", "too_wide", m.width_m - slack_u > c.width_m[1]),
            ("size", "too_short", ~m.clipped & (m.tall_m + slack_v < c.tall_m[0])),
            ("size", "too_tall", m.tall_m - slack_v > c.tall_m[1]),
            ("path", "off_path", judged_path & (m.path_m > c.path_m))]
        for gate, why, bad in checks:
            if gate not in lim.gates:
                continue
            hit = sel & bad & (reason == "")
            reason[hit] = why
    keep = reason == ""
    counts: dict[str, int] = {}
    for cls, why in zip(det.cls[~keep], reason[~keep], strict=True):
        key = f"{cls}:{why}"
        counts[key] = counts.get(key, 0) + 1
    return keep.astype(bool), dict(sorted(counts.items()))


def camera_height_m(session: Session, default: float = 1.4) -> float:
    """The camera's height above the road: the bundle manifest's ``camera.height_m``."""
    cam = session.manifest.get("camera")
    h = cam.get("height_m") if isinstance(cam, dict) else None
    return float(h) if isinstance(h, int | float) and np.isfinite(h) and h > 0 else default


def gate_located(session: Session, poses: FramePoses, keyframes: NDArray[np.int64],
                 det: Detections, located_llh: F64, limits: GateLimits | None = None,
                 ) -> tuple[NDArray[np.bool_], dict[str, int]]:
    """:func:`gate_detections` with what the pipeline holds after locating: each detection's
    camera position from ``poses`` at its frame, the drive path from the keyframes' poses,
    ``K`` and the image size from the session's intrinsics, the camera height from its
    manifest. Without intrinsics every detection is kept."""
    k = session.intrinsics
    if k is None or not len(det):
        return np.ones(len(det), dtype=bool), {}
    return gate_detections(det, located_llh, poses.position_llh[det.frame], k.K,
                           poses.position_llh[np.asarray(keyframes, dtype=np.int64)], limits,
                           camera_height_m(session), (k.width, k.height))

