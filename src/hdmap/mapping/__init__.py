"""The map-update engine (pure: numpy, scipy, scikit-learn; no database, no network)."""

from hdmap.mapping.types import (
    CLASSES,
    Candidate,
    MapDiff,
    MapObject,
    Observation,
    Params,
    SessionEvidence,
)
from hdmap.mapping.update import replay, update

__all__ = ["CLASSES", "Candidate", "MapDiff", "MapObject", "Observation", "Params",
           "SessionEvidence", "replay", "update"]
