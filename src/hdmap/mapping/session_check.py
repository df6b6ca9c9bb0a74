"""Is a session fit to change the map? Checked against the surveyed objects it faced.

A covered or blind camera, a detector that fails on one phone, a night drive without lights
or a position fix shifted by more than the matching distance all look, to the existence
estimate, like a street whose objects are gone: every object the session faced is a miss.
Before a session's misses count, :func:`check_session` compares it with the fleet:

* **hit rate**: of the surveyed objects it faced (its passes), how many it observed, against
  how many the fleet's detection model (fitted to all sessions, per light and class:
  :mod:`hdmap.mapping.detection_fit`) expects it to observe, ``sum(p_pass)``; overall and per
  class. A session (or one of its classes) expected to observe at least
  ``min_expected_hits`` objects that observed fewer than ``min_ratio`` of that, and whose
  count is that low with probability below ``alpha`` under the model (Poisson-binomial
  tail), is far below the fleet: ``session.blind`` (``session.class_blind`` when only some
  classes fail);
* **offset**: the median horizontal distance from its observations to the nearest surveyed
  object of the same class (within ``offset_search_m``; after the map-aided correction),
  over at least ``min_offset_pairs`` observations: above the matching distance, its
  positions do not agree with the map, ``session.offset``.

A quarantined session contributes no misses, no sightings and no candidates
(:func:`hdmap.mapping.derive.replay`). Pure: passes, observations and objects in, a verdict
out.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from hdmap.geo.geodesy import enu_from_geodetic
from hdmap.mapping.existence import DetectionModel, Pass, at_least
from hdmap.mapping.match import MapIndex
from hdmap.mapping.types import MapObject, Observation

BLIND = "session.blind"
CLASS_BLIND = "session.class_blind"
OFFSET = "session.offset"
CODES: tuple[str, ...] = (BLIND, CLASS_BLIND, OFFSET)


@dataclass(frozen=True, slots=True)
class CheckParams:
    """The session check's thresholds (docs/algorithm.md, "Sessions that cannot harm")."""

    min_expected_hits: float = 5.0  # judge a session (a class) expected to see this many
    min_ratio: float = 0.5  # observed / expected below this ...
    alpha: float = 1e-3  # ... and this unlikely under the fleet's model: far below the fleet
    offset_search_m: float = 10.0  # pair observations with surveyed objects this close
    min_offset_pairs: int = 5  # judge the offset of a session with this many pairs
    # above this median distance (m) to the map a session's positions disagree with it;
    # None: the matching distance of the session's commonest class
    max_offset_m: float | None = None
    enabled: bool = True


@dataclass(frozen=True, slots=True)
class Tally:
    """One session's passes of surveyed objects (of one class, or all): how many it faced,
    observed, and was expected to observe; ``p_low``: the chance of observing this few."""

    faced: int
    hits: int
    expected: float
    p_low: float

    @property
    def ratio(self) -> float | None:
        return None if self.expected <= 0 else round(self.hits / self.expected, 3)


@dataclass(frozen=True, slots=True)
class SessionCheck:
    """The verdict on one session: ``code`` is ``None`` when it may change the map, else
    one of :data:`CODES`; ``message`` says why, for the job and the operators."""

    session_id: str
    code: str | None
    overall: Tally
    by_class: Mapping[str, Tally] = field(default_factory=dict)
    offset_m: float | None = None
    message: str = ""

    @property
    def quarantined(self) -> bool:
        return self.code is not None

    def to_dict(self) -> dict[str, object]:
        return {"session_id": self.session_id, "code": self.code, "message": self.message,
                "faced": self.overall.faced, "hits": self.overall.hits,
                "expected_hits": round(self.overall.expected, 2),
                "hit_ratio": self.overall.ratio,
                "offset_m": None if self.offset_m is None else round(self.offset_m, 2),
                "by_class": {c: {"faced": t.faced, "hits": t.hits,
                                 "expected_hits": round(t.expected, 2), "hit_ratio": t.ratio}
                             for c, t in sorted(self.by_class.items())}}


@dataclass(frozen=True, slots=True)
class Faced:
    """One session facing one surveyed object: its class, the pass, whether it observed it."""

    cls: str
    pass_: Pass | None
    observed: bool


def tally(faced: Sequence[Faced], model: DetectionModel,
          min_frames: Mapping[str, int] | None = None) -> Tally:
    ps = [model.p_pass(f.cls, f.pass_, (min_frames or {}).get(f.cls, 3)) for f in faced]
    hits = sum(f.observed for f in faced)
    p_low = 1.0 - at_least(ps, hits + 1) if hits < len(ps) else 1.0
    return Tally(len(faced), hits, float(sum(ps)), max(0.0, p_low))


def _far_below(t: Tally, params: CheckParams) -> bool:
    return (t.expected >= params.min_expected_hits and t.hits < params.min_ratio * t.expected
            and t.p_low < params.alpha)


def offset_to_map(observations: Sequence[Observation], survey: Sequence[MapObject],
                  search_m: float) -> tuple[float | None, int]:
    """Median horizontal distance (m) from each observation to the nearest surveyed object
    of its class within ``search_m``, and how many observations had one (None: none)."""
    if not observations or not survey:
        return None, 0
    origin = np.array(observations[0].llh)
    index = MapIndex(list(survey), origin, horizontal=True)
    enu = enu_from_geodetic(np.array([o.llh for o in observations]), origin)
    dists: list[float] = []
    for o, p in zip(observations, enu, strict=True):
        ix = index.by_class.get(o.cls)
        if ix is None:
            continue
        d, _ = ix.tree.query(p[:index.dims], distance_upper_bound=search_m)
        if np.isfinite(d):
            dists.append(float(d))
    return (float(np.median(dists)) if dists else None), len(dists)


def check_session(session_id: str, faced: Sequence[Faced], observations: Sequence[Observation],
                  survey: Sequence[MapObject], model: DetectionModel, match_m: Mapping[str, float],
                  params: CheckParams | None = None,
                  min_frames: Mapping[str, int] | None = None) -> SessionCheck:
    """The verdict on one session from its passes of surveyed objects (``faced``), its
    observations (after the map-aided correction) and the surveyed objects around it,
    against the fleet's detection ``model``; ``match_m``: the matching distance per class."""
    p = params or CheckParams()
    overall = tally(faced, model, min_frames)
    by_cls: dict[str, list[Faced]] = {}
    for f in faced:
        by_cls.setdefault(f.cls, []).append(f)
    by_class = {c: tally(v, model, min_frames) for c, v in sorted(by_cls.items())}
    offset_m, pairs = offset_to_map(observations, survey, p.offset_search_m)
    if not p.enabled:
        return SessionCheck(session_id, None, overall, by_class, offset_m)
    limit = p.max_offset_m
    if limit is None:
        common = max(by_cls, key=lambda c: len(by_cls[c])) if by_cls else ""
        limit = match_m.get(common, 3.0)
    if offset_m is not None and pairs >= p.min_offset_pairs and offset_m > limit:
        return SessionCheck(session_id, OFFSET, overall, by_class, offset_m,
                            f"its observations lie {offset_m:.1f} m (median) from the "
                            f"surveyed objects, beyond the matching distance {limit:g} m")
    if _far_below(overall, p):
        return SessionCheck(session_id, BLIND, overall, by_class, offset_m,
                            f"it observed {overall.hits} of the {overall.faced} surveyed "
                            f"objects it faced, where the fleet's rate expects "
                            f"{overall.expected:.1f}")
    low = [c for c, t in by_class.items() if _far_below(t, p)]
    if low:
        what = ", ".join(f"{c} {by_class[c].hits} of {by_class[c].faced} (expected "
                         f"{by_class[c].expected:.1f})" for c in low)
        return SessionCheck(session_id, CLASS_BLIND, overall, by_class, offset_m,
                            f"far below the fleet for {what}")
    return SessionCheck(session_id, None, overall, by_class, offset_m)
