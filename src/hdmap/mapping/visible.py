"""Which map objects a session should have seen (only these can collect a miss), and, for
the existence estimate, at which ranges and angles it saw them (:func:`visible_passes`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hdmap.geo.visibility import Occluders, frames_seeing, in_view
from hdmap.mapping.existence import Pass
from hdmap.mapping.types import MapObject, Params, ViewTrack


def visible_ids(objects: Sequence[MapObject], views: ViewTrack, params: Params) -> set[str]:
    """Active objects in view, within their class's reliable range (and the views'
    ``max_range_m``), in at least ``params.visible_min_frames`` keyframes, and not hidden
    behind something detected nearer in that keyframe (a parked car)."""
    active = [o for o in objects if o.status == "active"]
    n = frames_seeing(_llh(active), views.position_llh, views.ned_from_camera, views.K,
                      views.width, views.height, max_depth_m=reach(active, views, params),
                      occluders=occluders(views))
    return {o.object_id for o, c in zip(active, n, strict=True)
            if c >= params.visible_min_frames}


def visible_passes(objects: Sequence[MapObject], views: ViewTrack, params: Params,
                   statuses: tuple[str, ...] = ("active", "deleted")) -> dict[str, Pass]:
    """The objects :func:`visible_ids` would return (same frustum, ranges, occlusion and
    ``visible_min_frames``; by default also objects the existence estimate has deleted, which
    a later pass can bring back), each with its :class:`Pass`: per keyframe in view the
    camera-frame depth (m) and the angle off the optical axis (rad), and ``views.light``."""
    half_fov = float(np.arctan2(views.width / 2, views.K[0, 0]))
    chosen = [o for o in objects if o.status in statuses]
    pairs = in_view(_llh(chosen), views.position_llh, views.ned_from_camera, views.K,
                    views.width, views.height, max_depth_m=reach(chosen, views, params),
                    occluders=occluders(views))
    out: dict[str, Pass] = {}
    for o, at in zip(chosen, pairs.per_object(len(chosen)), strict=True):
        if at.stop - at.start >= params.visible_min_frames:
            out[o.object_id] = Pass(tuple(pairs.z_m[at].tolist()),
                                    tuple(pairs.off_axis_rad[at].tolist()), half_fov,
                                    views.light)
    return out


def _llh(objects: Sequence[MapObject]) -> np.ndarray:
    return np.array([o.llh for o in objects], dtype=np.float64).reshape(-1, 3)


def reach(objects: Sequence[MapObject], views: ViewTrack, params: Params) -> np.ndarray:
    """Per object, how far its class is reliably seen (m), at most the views' range."""
    return np.array([min(params.visible_range_m.get(o.cls, 40.0), views.max_range_m)
                     for o in objects], dtype=np.float64)


def occluders(views: ViewTrack) -> Occluders | None:
    """The detections of the views that may hide an object behind them (None: none)."""
    if not len(views.occ_frame):
        return None
    return Occluders(views.occ_frame, views.occ_box_xyxy, views.occ_depth_m,
                     fx=float(views.K[0, 0]))
