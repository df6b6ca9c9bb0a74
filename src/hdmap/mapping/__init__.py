"""The map-update engine (pure: numpy, scipy, scikit-learn; no database, no network)."""

from hdmap.mapping.derive import replay
from hdmap.mapping.types import (
    CLASSES,
    Candidate,
    MapDiff,
    MapObject,
    Observation,
    Params,
    SessionEvidence,
)
from hdmap.mapping.update import update

__all__ = ["CLASSES", "Candidate", "MapDiff", "MapObject", "Observation", "Params",
           "SessionEvidence", "replay", "update"]
