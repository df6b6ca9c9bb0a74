"""Plain data of the map-update engine. Positions are geodetic WGS84 ``llh`` (lat deg, lon deg,
ellipsoidal height m); spreads are ENU covariances in m^2; times ``t_ns`` (Unix epoch UTC)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from hdmap.mapping.existence import ExistenceParams, Pass
    from hdmap.mapping.session_check import CheckParams, SessionCheck

F64 = NDArray[np.float64]

CLASSES: tuple[str, ...] = (
    "pavement_marking_white_solid", "traffic_light_pole", "traffic_light", "pedestrian_bridge",
    "manhole", "dynamic_obstacle", "hydrant", "cone", "post", "bus_stop_sign", "barrier",
    "landmark",
)

# Flat ground objects: other objects may stand on or over them (a car over a manhole)
FLAT_CLASSES: tuple[str, ...] = ("pavement_marking_white_solid", "manhole")

# Per-class defaults (metres). Small street furniture is matched tightly; long or large objects
# (markings, bridges) whose detected centre wanders along them get more room.
DEFAULT_MATCH_M: dict[str, float] = {c: 3.0 for c in CLASSES} | {
    "pavement_marking_white_solid": 5.0, "pedestrian_bridge": 10.0, "traffic_light": 4.0,
    "barrier": 4.0, "bus_stop_sign": 3.5}
DEFAULT_EPS_M: dict[str, float] = {c: 1.5 for c in CLASSES} | {
    "pavement_marking_white_solid": 3.0, "pedestrian_bridge": 6.0}

# Distance up to which a phone detector at 640 px finds each class (its box stays at least 2
# px on its short side and 10 px on its long side): flat markings and manholes go first.
DEFAULT_RANGE_M: dict[str, float] = {c: 40.0 for c in CLASSES} | {
    "post": 30.0, "manhole": 12.0, "pavement_marking_white_solid": 10.0, "hydrant": 35.0,
    "cone": 35.0, "traffic_light_pole": 50.0, "traffic_light": 60.0, "pedestrian_bridge": 80.0,
    "landmark": 60.0, "barrier": 50.0, "bus_stop_sign": 60.0}


def _existence_params() -> ExistenceParams:
    from hdmap.mapping.existence import ExistenceParams  # existence imports this module

    return ExistenceParams()


def _check_params() -> CheckParams:
    from hdmap.mapping.session_check import CheckParams  # it imports this module

    return CheckParams()


@dataclass(frozen=True, slots=True)
class Params:
    """Every knob of the engine; docs/algorithm.md gives each default and why."""

    eps_m: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_EPS_M))
    min_samples: dict[str, int] = field(default_factory=lambda: {c: 3 for c in CLASSES})
    match_m: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_MATCH_M))
    gating: Literal["euclidean", "mahalanobis"] = "euclidean"
    mahalanobis_gate: float = 3.0  # sigma: sqrt of the chi-square distance in ENU
    adding_threshold: int = 2  # ADD when supported by MORE than this many distinct sessions
    duplicate_factor: float = 2.0  # see mapping.promote.promote: the duplicate guard
    # ... and classes whose errors reach farther (m, replacing duplicate_factor x match_m;
    # also their split_merge_m): a traffic-light pole is ranged from its foot, which at
    # night the headlights do not reach, so one session places it 5-8 m too far
    duplicate_m: dict[str, float] = field(
        default_factory=lambda: {"traffic_light_pole": 9.0})
    # promote's other guards: a cluster this close (m) to an active object of another
    # standing class is that object misclassified; a cluster observed by fewer than this
    # share of the sessions that faced its place is an error some passes repeat (0: off)
    colocated_m: float = 0.5
    add_min_share: float = 0.5
    # and a cluster whose median confidence is below this percentile of the confidences of
    # the observations the sessions matched to surveyed objects of its class (once there
    # are this many; 0: off) does not look like its class
    add_confidence_percentile: float = 5.0
    add_min_confidence_matches: int = 20
    # that floor per class fixed (None: from the matched confidences so far, as a replay
    # goes): the incremental apply's, fitted with its frozen model (mapping.derive.fit_state)
    frozen_floors: dict[str, float] | None = None
    deleting_threshold: int = 3  # DELETE when misses exceed this
    # "visible": misses counted by sessions that faced the object; "region": by every session
    # over the region (the paper); "evidence": a log-odds existence belief (mapping.existence)
    delete_rule: Literal["visible", "region", "evidence"] = "evidence"
    existence: ExistenceParams = field(default_factory=_existence_params)
    # the check of each session against the surveyed objects it faced (evidence rule):
    # mapping.session_check; a session far below the fleet contributes nothing
    session_check: CheckParams = field(default_factory=_check_params)
    # how a store applies a session: "replay" re-derives the closure of its region from all
    # its evidence (the fit at every apply); "incremental" steps the stored state with the
    # stored (frozen) detection model when the session is the latest there, and replays
    # with that model otherwise (hdmap.store.apply; refits are periodic: `hdmap map refit`)
    apply_mode: Literal["replay", "incremental"] = "replay"
    # incremental: refit the model (and replay if it moved by more than refit_tolerance)
    # after every this many fast applies in the store (the task hdmap.refit; 0: only
    # `hdmap map refit` or the beat schedule)
    refit_every: int = 0
    refit_tolerance: float = 0.01
    reset_misses_on_match: bool = True
    refine_position: bool = False
    # an object the engine added moves to the mean of every session that saw it (a
    # surveyed object keeps its surveyed position unless refine_position)
    refine_added: bool = True
    skip_dynamic: bool = True  # dynamic obstacles never become map objects
    horizontal: bool = True  # match and merge on east-north distance; heights do not decide
    # how far the perception reliably sees each class (m): only objects this close can miss
    visible_range_m: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_RANGE_M))
    visible_min_frames: int = 5  # keyframes an object must be in view to count a miss
    # one session's two clusters of a class this close (m) whose keyframes never coincide are
    # one object seen from near and from far: only the near one is kept (mapping.cluster.
    # one_per_object); 0 turns it off for the class
    split_merge_m: dict[str, float] = field(
        default_factory=lambda: {c: 2.0 * DEFAULT_MATCH_M[c] for c in CLASSES}
        | {"traffic_light_pole": 9.0})

    def match_radius(self, cls: str) -> float:
        return self.match_m.get(cls, 3.0)

    def duplicate_radius(self, cls: str) -> float:
        return self.duplicate_m.get(cls, self.duplicate_factor * self.match_radius(cls))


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
    # mean east-north vector from the camera to the detections (m); lets the map-aided
    # correction (hdmap.mapping.align) separate a heading error from a position bias
    view_en_m: tuple[float, float] | None = None


ADDED_PREFIX = "add:"  # ids of objects the engine added from phone evidence


def phone_made(object_id: str) -> bool:
    """True for an object the engine added (not from the surveyed map)."""
    return object_id.startswith(ADDED_PREFIX)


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
    # delete_rule "evidence": the sum of the log-likelihood ratios of the passes so far
    existence_llr: float = 0.0


@dataclass(frozen=True, slots=True)
class Candidate:
    """An unassigned observation waiting for support from other sessions."""

    observation: Observation


@dataclass(frozen=True, slots=True)
class ViewTrack:
    """Where a session's camera looked: per keyframe the camera position (F, 3) llh and
    ``ned_from_camera`` (F, 3, 3) (corrected by the map-aided alignment), the intrinsics
    ``K`` (3, 3) and image size, and the boxes it detected (occluders): ``occ_frame`` (D,)
    keyframe position, ``occ_box_xyxy`` (D, 4) pixels, ``occ_depth_m`` (D,) metres.
    Kept with the evidence so that visibility can be decided against whatever the map holds
    when the session is (re)applied."""

    position_llh: F64
    ned_from_camera: F64
    K: F64
    width: int
    height: int
    occ_frame: NDArray[np.int64]
    occ_box_xyxy: F64
    occ_depth_m: F64
    max_range_m: float = 40.0
    light: str = "day"  # day, dusk or night (hdmap.mapping.existence.light_from_manifest)


@dataclass(frozen=True, slots=True)
class SessionEvidence:
    """What one session contributes: its observations, and either the ids of the map objects
    it could see (``visible_ids``) or where it looked (``views``, decided at apply time)."""

    session_id: str
    t_ns: int
    observations: tuple[Observation, ...]
    visible_ids: frozenset[str] = frozenset()
    views: ViewTrack | None = None
    # without views, for delete_rule "evidence": how it faced each object (ids as visible_ids)
    passes: Mapping[str, Pass] = field(default_factory=dict)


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
    # per observation of the session, the id of the map object it matched (None: none)
    matched: list[str | None] = field(default_factory=list)
    # replay: each session's check against the surveyed objects (mapping.session_check)
    checks: dict[str, SessionCheck] = field(default_factory=dict)
