"""The store tests' scene (tests/integration/scene.py) with one more planted change: every
session sees ``MOVED`` 2.5 m east of where it was surveyed, and with ``PARAMS``
(refine_position) the first sighting moves it there. So applying ``sessions()`` makes adds,
deletes and a move."""

from __future__ import annotations

import dataclasses

from hdmap.mapping.types import Params, SessionEvidence
from tests.integration import scene

MOVED = "post-20"
# the scene's timeline (a delete at the fourth miss) is the count rule's
PARAMS = Params(refine_position=True, delete_rule="visible")


def sessions(n: int = 8) -> list[SessionEvidence]:
    """The scene's ``n`` sessions (the first eight are the same whatever ``n``; only the
    first five see the cone)."""
    out = []
    for ev in scene.sessions(n):
        obs = tuple(dataclasses.replace(o, llh=scene.llh(200 + 2.5, -8.0))
                    if o.obs_id.endswith(":post:20") else o for o in ev.observations)
        out.append(dataclasses.replace(ev, observations=obs))
    return out
