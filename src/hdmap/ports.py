"""The small interfaces the pipeline needs; adapters (ONNX models, the simulator's oracle,
PostGIS, SQLite, memory, S3) implement them. The pipeline imports only these."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from hdmap.bundle.model import Session
from hdmap.mapping.types import Candidate, MapObject

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Detections:
    """Per-frame detections of one session, flat: ``frame`` (N,) index into the session's
    frames; ``cls`` (N,) our class names; ``confidence`` (N,) 0-1; ``box_xyxy`` (N, 4) image
    pixels [u0, v0, u1, v1] (u right, v down, distorted as recorded); ``depth_m`` (N,) depth Z
    at the box centre (metres, NaN when the perception has none)."""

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
    """Detector + depth for a session's frames (``frames``: indices to process)."""

    name: str

    def detect(self, session: Session, frames: NDArray[np.int64]) -> Detections: ...


@dataclass(frozen=True, slots=True)
class Region:
    """A query region: bounding box in degrees (WGS84)."""

    min_lat: float
    min_lon: float
    max_lat: float
    max_lon: float


class MapStore(Protocol):
    """Where the HD map lives. ``apply`` is atomic and idempotent per session id."""

    def objects_in(self, region: Region) -> list[MapObject]: ...

    def candidates_in(self, region: Region) -> list[Candidate]: ...

    def apply(self, session_id: str, region: Region, objects: Sequence[MapObject],
              candidates: Sequence[Candidate], t_ns: int) -> bool: ...

    def all_objects(self) -> list[MapObject]: ...
