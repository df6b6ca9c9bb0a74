"""The small interfaces the pipeline needs; adapters (ONNX models, the simulator's oracle,
PostGIS, SQLite, memory, S3) implement them. The pipeline imports only these."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from hdmap.bundle.model import Session
from hdmap.mapping.history import (
    Box,
    Change,
    ChangeFilter,
    DiffEntry,
    ObjectFilter,
    RevisionInfo,
    StoredObject,
)
from hdmap.mapping.review import Decision, Proposal
from hdmap.mapping.types import Candidate, MapDiff, MapObject, Params, SessionEvidence

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class FramePoses:
    """Per frame: ``t_ns``, camera ``position_llh`` (N, 3), ``ned_from_camera`` (N, 3, 3) with
    true-north heading, ``usable`` (N,) and ``reason`` (N,) ('' when usable)."""

    t_ns: NDArray[np.int64]
    position_llh: F64
    ned_from_camera: F64
    usable: NDArray[np.bool_]
    reason: NDArray[np.str_]
    declination_deg: float
    # the attitude's tilt error removed by levelling (hdmap.geo.level): median north / east
    # degrees; None when not levelled
    tilt_deg: tuple[float, float] | None = None


#: ``Detections.meta`` key: the frames on which every detector ran
FULLY_DETECTED = "fully_detected_frames"


@dataclass(frozen=True, slots=True)
class Detections:
    """Per-frame detections of one session, flat: ``frame`` (N,) index into the session's
    frames; ``cls`` (N,) our class names; ``confidence`` (N,) 0-1; ``box_xyxy`` (N, 4) image
    pixels [u0, v0, u1, v1] (u right, v down, distorted as recorded); ``depth_m`` (N,) depth Z
    at the box centre (metres, NaN when the perception has none). ``meta[FULLY_DETECTED]``
    (when present): the frames every detector of the perception ran on (a strided detector
    skips the others); absent: every detector ran on every frame asked for."""

    frame: NDArray[np.int64]
    cls: NDArray[np.str_]
    confidence: F64
    box_xyxy: F64
    depth_m: F64
    meta: dict[str, object] = field(default_factory=dict)

    @staticmethod
    def empty() -> Detections:
        return Detections(np.empty(0, np.int64), np.empty(0, "<U32"), np.empty(0),
                          np.empty((0, 4)), np.empty(0))

    def __len__(self) -> int:
        return int(self.frame.shape[0])

    def centre_uv(self) -> F64:
        b = self.box_xyxy
        return np.column_stack([(b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2])

    def select(self, mask: NDArray[np.bool_]) -> Detections:
        return Detections(self.frame[mask], self.cls[mask], self.confidence[mask],
                          self.box_xyxy[mask], self.depth_m[mask], self.meta)


class Perception(Protocol):
    """Detector + depth for a session's frames (``frames``: indices to process). ``poses``:
    the frame poses the pipeline computed (from the one set of options), for perceptions
    that range by geometry; ``progress(done, total)`` is called as frames are processed.
    ``Detections.meta["timings_s"]`` may hold seconds per sub-stage (decode, detect, depth)."""

    name: str

    def detect(self, session: Session, frames: NDArray[np.int64], *,
               poses: FramePoses | None = None,
               progress: Callable[[int, int], None] | None = None) -> Detections: ...


@dataclass(frozen=True, slots=True)
class Region:
    """A query region: bounding box in degrees (WGS84)."""

    min_lat: float
    min_lon: float
    max_lat: float
    max_lon: float

    def contains(self, llh: tuple[float, float, float]) -> bool:
        return self.min_lat <= llh[0] <= self.max_lat and self.min_lon <= llh[1] <= self.max_lon

    def intersects(self, other: Region) -> bool:
        return not (other.min_lat > self.max_lat or other.max_lat < self.min_lat
                    or other.min_lon > self.max_lon or other.max_lon < self.min_lon)

    def union(self, other: Region) -> Region:
        return Region(min(self.min_lat, other.min_lat), min(self.min_lon, other.min_lon),
                      max(self.max_lat, other.max_lat), max(self.max_lon, other.max_lon))

    @staticmethod
    def around(lat: float, lon: float, radius_m: float) -> Region:
        """The bounding box of a circle (WGS84 mean radius; slightly larger, never smaller)."""
        dlat = np.degrees(radius_m / 6_335_439.0)  # meridian radius of curvature at the equator
        dlon = dlat / max(np.cos(np.radians(min(abs(lat) + dlat, 89.9))), 1e-6)
        return Region(lat - dlat, lon - dlon, lat + dlat, lon + dlon)


class MapStore(Protocol):
    """Where the HD map lives. Surveyed objects are kept as imported; the current map is
    derived from them and every session's evidence (``hdmap.mapping.replay``), so it does not
    depend on the order sessions arrive in. ``apply`` is atomic, serialised per area, and
    idempotent per session id (``MapDiff.applied`` is false for a session seen before)."""

    def objects_in(self, region: Region) -> list[MapObject]: ...

    def survey_objects_in(self, region: Region) -> list[MapObject]: ...

    def candidates_in(self, region: Region) -> list[Candidate]: ...

    def apply(self, evidence: SessionEvidence, region: Region, params: Params,
              dry_run: bool = False) -> MapDiff: ...

    def all_objects(self) -> list[MapObject]: ...


@runtime_checkable
class MapHistory(Protocol):
    """The read side of a map store's history (every store implements it): revisions (one
    per applied session, numbered in the order applied), their changes with positions before
    and after and the evidence, net diffs between two revisions, and the current objects.
    Paged reads return ``(items, number_matched)``; items are in a stable order (changes by
    id, objects by id), so ``offset`` pages through them."""

    def revisions(self) -> list[RevisionInfo]: ...

    def revision_at(self, t_ns: int) -> int:
        """The last revision applied at or before ``t_ns`` (0 before the first)."""
        ...

    def changes(self, where: ChangeFilter, limit: int | None = None,
                offset: int = 0) -> tuple[list[Change], int]: ...

    def change(self, change_id: int) -> Change | None: ...

    def object_history(self, object_id: str) -> list[Change]:
        """Every change of one object (all actions, keeps included), oldest first."""
        ...

    def diff(self, rev_from: int, rev_to: int, box: Box | None = None) -> list[DiffEntry]:
        """The net change of each object from the map after ``rev_from`` to the map after
        ``rev_to`` (``rev_from`` < ``rev_to``)."""
        ...

    def objects(self, where: ObjectFilter, limit: int | None = None,
                offset: int = 0) -> tuple[list[StoredObject], int]: ...

    def object(self, object_id: str) -> StoredObject | None: ...


@runtime_checkable
class MapReview(Protocol):
    """Review of the map's changes (``hdmap.mapping.review``): one proposal per add, delete
    and move, settled by the auto-apply policy or by a reviewer; every store implements it.
    ``decide`` is a compare-and-set on the proposal's version: it raises
    ``ReviewError`` ``review.stale`` when ``if_version`` is not the current one,
    ``review.bad_transition``, ``review.not_found``, ``review.bad_action``."""

    def proposals(self, states: frozenset[str] | None = None, limit: int | None = None,
                  offset: int = 0) -> tuple[list[Proposal], int]: ...

    def proposal(self, proposal_id: int) -> Proposal | None: ...

    def decisions(self, proposal_id: int) -> list[Decision]: ...

    def decide(self, proposal_id: int, action: str, reviewer: str, comment: str,
               if_version: int) -> Proposal: ...
