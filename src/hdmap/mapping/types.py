"""Plain data of the map-update engine. Positions are geodetic WGS84 ``llh`` (lat deg, lon deg,
ellipsoidal height m); spreads are ENU covariances in m^2; times ``t_ns`` (Unix epoch UTC)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]

CLASSES: tuple[str, ...] = (
    "pavement_marking_white_solid", "traffic_light_pole", "traffic_light", "pedestrian_bridge",
    "manhole", "dynamic_obstacle", "hydrant", "cone", "post", "bus_stop_sign", "barrier",
    "landmark",
)

# Per-class defaults (metres). Small street furniture is matched tightly; long or large objects
# (markings, bridges) whose detected centre wanders along them get more room.
DEFAULT_MATCH_M: dict[str, float] = {c: 3.0 for c in CLASSES} | {
    "pavement_marking_white_solid": 5.0, "pedestrian_bridge": 10.0, "traffic_light": 4.0,
    "barrier": 4.0, "bus_stop_sign": 3.5}
DEFAULT_EPS_M: dict[str, float] = {c: 1.5 for c in CLASSES} | {
    "pavement_marking_white_solid": 3.0, "pedestrian_bridge": 6.0}


@dataclass(frozen=True, slots=True)
class Params:
    """Every knob of the engine; docs/algorithm.md gives each default and why."""

    eps_m: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_EPS_M))
    min_samples: dict[str, int] = field(default_factory=lambda: {c: 3 for c in CLASSES})
    match_m: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_MATCH_M))
    gating: Literal["euclidean", "mahalanobis"] = "euclidean"
    mahalanobis_gate: float = 3.0  # sigma: sqrt of the chi-square distance in ENU
    adding_threshold: int = 2  # ADD when supported by MORE than this many distinct sessions
    deleting_threshold: int = 3  # DELETE when misses exceed this
    delete_rule: Literal["visible", "region"] = "visible"
    reset_misses_on_match: bool = True
    refine_position: bool = False
    skip_dynamic: bool = True  # dynamic obstacles never become map objects

    def match_radius(self, cls: str) -> float:
        return self.match_m.get(cls, 3.0)


@dataclass(frozen=True, slots=True)
class Observation:
    """One object seen by one session: a cluster of per-frame detections."""

    obs_id: str
    session_id: str
    device_id: str
    t_ns: int
    cls: str
    llh: tuple[float, float, float]
    cov_enu_m2: tuple[tuple[float, ...], ...] = ((1.0, 0, 0), (0, 1.0, 0), (0, 0, 1.0))
    n_frames: int = 1
    mean_confidence: float = 1.0
    gnss_h_acc_m: float = 0.0


@dataclass(frozen=True, slots=True)
class MapObject:
    """An HD-map object and its bookkeeping. ``seen_by``/``missed_by`` make updates idempotent."""

    object_id: str
    cls: str
    llh: tuple[float, float, float]
    status: Literal["active", "deleted"] = "active"
    first_seen_ns: int | None = None
    last_seen_ns: int | None = None
    support: int = 0
    misses: int = 0
    seen_by: frozenset[str] = frozenset()
    missed_by: frozenset[str] = frozenset()


@dataclass(frozen=True, slots=True)
class Candidate:
    """An unassigned observation waiting for support from other sessions."""

    observation: Observation


@dataclass(frozen=True, slots=True)
class SessionEvidence:
    """What one session contributes: its observations and the map objects it could see."""

    session_id: str
    t_ns: int
    observations: tuple[Observation, ...]
    visible_ids: frozenset[str]


@dataclass(slots=True)
class MapDiff:
    """The result of applying evidence: changes plus the whole new state."""

    adds: list[MapObject] = field(default_factory=list)
    deletes: list[str] = field(default_factory=list)
    keeps: list[str] = field(default_factory=list)
    objects: list[MapObject] = field(default_factory=list)
    candidates: list[Candidate] = field(default_factory=list)
    counters: dict[str, int] = field(default_factory=dict)
    applied: bool = True  # False when the session had already been applied
