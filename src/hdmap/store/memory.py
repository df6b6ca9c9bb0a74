"""An in-memory :class:`hdmap.ports.MapStore` (tests, benchmarks, the demo until a database
is configured). Same contract as the database stores: atomic, idempotent per session."""

from __future__ import annotations

import threading
from collections.abc import Iterable, Sequence

from hdmap.mapping.types import Candidate, MapObject
from hdmap.ports import Region


def in_region(llh: tuple[float, float, float], r: Region) -> bool:
    return r.min_lat <= llh[0] <= r.max_lat and r.min_lon <= llh[1] <= r.max_lon


class MemoryMapStore:
    def __init__(self, objects: Iterable[MapObject] = ()) -> None:
        self._objects: dict[str, MapObject] = {o.object_id: o for o in objects}
        self._candidates: dict[str, Candidate] = {}
        self._applied: dict[str, int] = {}
        self._lock = threading.Lock()

    def objects_in(self, region: Region) -> list[MapObject]:
        with self._lock:
            return sorted((o for o in self._objects.values() if in_region(o.llh, region)),
                          key=lambda o: o.object_id)

    def candidates_in(self, region: Region) -> list[Candidate]:
        with self._lock:
            return sorted((c for c in self._candidates.values()
                           if in_region(c.observation.llh, region)),
                          key=lambda c: c.observation.obs_id)

    def apply(self, session_id: str, region: Region, objects: Sequence[MapObject],
              candidates: Sequence[Candidate], t_ns: int) -> bool:
        """Replace the region's objects and candidates with the session's result; False (and
        no change) when this session was applied before."""
        with self._lock:
            if session_id in self._applied:
                return False
            for cid in [k for k, c in self._candidates.items()
                        if in_region(c.observation.llh, region)]:
                del self._candidates[cid]
            for o in objects:
                self._objects[o.object_id] = o
            for c in candidates:
                self._candidates[c.observation.obs_id] = c
            self._applied[session_id] = t_ns
            return True

    def all_objects(self) -> list[MapObject]:
        with self._lock:
            return sorted(self._objects.values(), key=lambda o: o.object_id)

    def applied_sessions(self) -> dict[str, int]:
        with self._lock:
            return dict(self._applied)
