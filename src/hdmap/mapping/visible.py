"""Which map objects a session should have seen (only these can collect a miss), and, for
the existence estimate, at which ranges and angles it saw them (:func:`visible_passes`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from hdmap.geo.geodesy import ned_from_geodetic
from hdmap.geo.visibility import Occluders, frames_seeing
from hdmap.mapping.existence import Pass
from hdmap.mapping.types import MapObject, Params, ViewTrack


def visible_ids(objects: Sequence[MapObject], views: ViewTrack, params: Params) -> set[str]:
    """Active objects in view, within their class's reliable range (and the views'
    ``max_range_m``), in at least ``params.visible_min_frames`` keyframes, and not hidden
    behind something detected nearer in that keyframe (a parked car)."""
    occ = None
    if len(views.occ_frame):
        occ = Occluders(views.occ_frame, views.occ_box_xyxy, views.occ_depth_m,
                        fx=float(views.K[0, 0]))
    out: set[str] = set()
    active = [o for o in objects if o.status == "active"]
    for cls in sorted({o.cls for o in active}):
        group = [o for o in active if o.cls == cls]
        n = frames_seeing(np.array([o.llh for o in group]), views.position_llh,
                          views.ned_from_camera, views.K, views.width, views.height,
                          max_depth_m=min(params.visible_range_m.get(cls, 40.0),
                                          views.max_range_m), occluders=occ)
        out |= {o.object_id for o, c in zip(group, n, strict=True)
                if c >= params.visible_min_frames}
    return out


def visible_passes(objects: Sequence[MapObject], views: ViewTrack, params: Params,
                   statuses: tuple[str, ...] = ("active", "deleted")) -> dict[str, Pass]:
    """The objects :func:`visible_ids` would return (same frustum, ranges, occlusion and
    ``visible_min_frames``; by default also objects the existence estimate has deleted, which
    a later pass can bring back), each with its :class:`Pass`: per keyframe in view the
    camera-frame depth (m) and the angle off the optical axis (rad), and ``views.light``."""
    occ = None
    if len(views.occ_frame):
        occ = Occluders(views.occ_frame, views.occ_box_xyxy, views.occ_depth_m,
                        fx=float(views.K[0, 0]))
    half_fov = float(np.arctan2(views.width / 2, views.K[0, 0]))
    out: dict[str, Pass] = {}
    chosen = [o for o in objects if o.status in statuses]
    for cls in sorted({o.cls for o in chosen}):
        group = [o for o in chosen if o.cls == cls]
        z, ang = frame_geometry(np.array([o.llh for o in group]), views,
                                min(params.visible_range_m.get(cls, 40.0), views.max_range_m),
                                occ)
        for o, zs, angs in zip(group, z, ang, strict=True):
            if len(zs) >= params.visible_min_frames:
                out[o.object_id] = Pass(tuple(zs), tuple(angs), half_fov, views.light)
    return out


def frame_geometry(objects_llh: np.ndarray, views: ViewTrack, max_depth_m: float,
                   occluders: Occluders | None, min_depth_m: float = 0.2
                   ) -> tuple[list[list[float]], list[list[float]]]:
    """Per object (M, 3 llh), the depth Z (m) and off-axis angle (rad) in each keyframe where
    it projects inside the image with Z in [``min_depth_m``, ``max_depth_m``] and is not
    hidden: the test of :func:`hdmap.geo.visibility.frames_seeing`, keeping the geometry."""
    m = len(objects_llh)
    zs: list[list[float]] = [[] for _ in range(m)]
    angs: list[list[float]] = [[] for _ in range(m)]
    cams = np.asarray(views.position_llh, dtype=np.float64).reshape(-1, 3)
    if m == 0 or len(cams) == 0:
        return zs, angs
    R = np.asarray(views.ned_from_camera, dtype=np.float64).reshape(-1, 3, 3)
    k = np.asarray(views.K, dtype=np.float64)
    obj_ned = ned_from_geodetic(objects_llh, cams[0])
    cam_ned = ned_from_geodetic(cams, cams[0])
    tree = cKDTree(obj_ned[:, :2])
    for f, near in enumerate(tree.query_ball_point(cam_ned[:, :2], r=max_depth_m)):
        if not near:
            continue
        idx = np.asarray(near, dtype=np.int64)
        pc = (obj_ned[idx] - cam_ned[f]) @ R[f]
        z = pc[:, 2]
        ok = (z >= min_depth_m) & (z <= max_depth_m)
        zc = np.where(ok, z, 1.0)
        u = k[0, 0] * pc[:, 0] / zc + k[0, 2]
        v = k[1, 1] * pc[:, 1] / zc + k[1, 2]
        ok &= (u >= 0) & (u <= views.width) & (v >= 0) & (v <= views.height)
        if occluders is not None and ok.any():
            ok &= ~occluders.hides(f, u, v, z)
        off = np.arctan2(np.hypot(pc[:, 0], pc[:, 1]), z)
        for i, zi, ai in zip(idx[ok], z[ok], off[ok], strict=True):
            zs[i].append(float(zi))
            angs[i].append(float(ai))
    return zs, angs
