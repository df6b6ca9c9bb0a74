"""Reviewers' rejections fed back to the engine (:func:`hdmap.mapping.derive.replay`).

A rejected **delete** of an object says the misses that proposed it were wrong (a parked
truck, a bad phone): those sessions' misses of it no longer count, and its belief gains
``Feedback.rejected_delete_llr`` (3.0 log-odds, about one close daylight miss), so the same
evidence cannot propose it again and new misses still can, with a higher bar. A rejected
**add** says the cluster was not an object: a cluster of the same class within the matching
distance of it stays pending unless more than ``adding_threshold`` sessions *other* than
those that made it see it. Accepting changes nothing: the engine's decision stands. Pure.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from hdmap.geo.geodesy import enu_from_geodetic

Llh = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Rejection:
    """One rejected proposal: the object, whether it was an add or a delete, its class and
    position, and the sessions behind it (a delete: those whose misses it had; an add: those
    that saw it)."""

    object_id: str
    action: Literal["add", "delete"]
    cls: str
    llh: Llh
    sessions: frozenset[str]


@dataclass(frozen=True, slots=True)
class Feedback:
    rejections: tuple[Rejection, ...] = ()
    rejected_delete_llr: float = 3.0
    _misses: dict[str, frozenset[str]] = field(default_factory=dict, compare=False)

    @staticmethod
    def of(rejections: Iterable[Rejection], rejected_delete_llr: float = 3.0) -> Feedback:
        rs = tuple(rejections)
        misses: dict[str, frozenset[str]] = {}
        for r in rs:
            if r.action == "delete":
                misses[r.object_id] = misses.get(r.object_id, frozenset()) | r.sessions
        return Feedback(rs, rejected_delete_llr, misses)

    def ignores_miss(self, object_id: str, session_id: str) -> bool:
        """Whether ``session_id``'s miss of ``object_id`` proposed a rejected delete."""
        return session_id in self._misses.get(object_id, frozenset())

    def bonus_llr(self, object_id: str) -> float:
        """What rejected deletes of ``object_id`` add to its belief (log-odds)."""
        return self.rejected_delete_llr if object_id in self._misses else 0.0

    def suppresses(self, cls: str, mean_enu: np.ndarray, origin_llh: np.ndarray,
                   sessions: set[str], radius_m: float, adding_threshold: int) -> bool:
        """Whether a rejected add of class ``cls`` within ``radius_m`` (horizontal) of a
        candidate cluster at ``mean_enu`` keeps it pending: it is, unless more than
        ``adding_threshold`` sessions other than those that made the rejected one see it."""
        for r in self.rejections:
            if r.action != "add" or r.cls != cls:
                continue
            at = enu_from_geodetic(np.array([r.llh]), origin_llh)[0]
            if float(np.hypot(*(at[:2] - mean_enu[:2]))) > radius_m:
                continue
            if len(sessions - r.sessions) <= adding_threshold:
                return True
        return False


NO_FEEDBACK = Feedback()
