"""Which map objects a session should have seen (only these can collect a miss)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hdmap.geo.visibility import Occluders, frames_seeing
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
