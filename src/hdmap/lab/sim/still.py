"""A built-in test image for ``hdmap models check`` (the simulator's street, no photo needed)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hdmap.lab.sim.render import Renderer
from hdmap.lab.sim.world import WorldSpec, build_world


def synthetic_frame(width: int = 640, height: int = 360) -> NDArray[np.uint8]:
    """A built-in test image: the simulator's street grid (seed 0) seen from a phone on the
    dashboard approaching an intersection (traffic lights, poles, a hydrant, posts)."""
    f = width / 2 / np.tan(np.radians(68.0) / 2)
    K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]])
    # camera axes in ENU: x right (south), y down, z forward (east)
    enu_from_camera = np.column_stack([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]])
    r = Renderer(build_world(WorldSpec(seed=0)), K, width, height)
    return r.render(np.array([-25.0, -3.5, 1.4]), enu_from_camera).bgr
