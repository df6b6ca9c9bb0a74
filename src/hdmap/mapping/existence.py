"""The existence estimate behind ``Params.delete_rule = "evidence"``: one log-odds belief per
map object, moved by every session that faced it.

A session that faced an object (a :class:`Pass`: in view in some keyframes, at known ranges
and angles, in known light) and produced no observation of it lowers the belief by the
log-likelihood ratio of a miss, ``log((1 - p) / (1 - p_false))``; one that observed it raises
it by ``log(p / p_false)``. ``p`` is the probability that the session would have observed the
object if it were there (:meth:`DetectionModel.p_pass`), ``p_false`` the probability that it
reports an observation matched to an object that is not there (a same-class neighbour within
the matching distance, a false positive). A miss from 8 m in daylight is strong evidence; a
miss from 45 m at night is almost none. The belief is the prior plus the *sum* of these
terms, so it depends on the set of passes only, never on their order; the object is deleted
while the belief is below ``delete_below`` and comes back when later detections lift it.

Pure: floats and tuples in, floats out.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from hdmap.mapping.types import CLASSES, DEFAULT_RANGE_M

LIGHTS: tuple[str, ...] = ("day", "dusk", "night")


@dataclass(frozen=True, slots=True)
class Pass:
    """One session facing one map object: per keyframe in which the object was in view (inside
    the image, within range, not hidden behind a nearer detection), its camera-frame depth
    ``range_m`` (metres) and its angle off the optical axis ``off_axis_rad``; the camera's
    half horizontal field of view ``half_fov_rad``; the session's ``light`` (day, dusk,
    night)."""

    range_m: tuple[float, ...]
    off_axis_rad: tuple[float, ...]
    half_fov_rad: float = 0.6
    light: str = "day"

    @property
    def n_frames(self) -> int:
        return len(self.range_m)


@dataclass(frozen=True, slots=True)
class DetectionModel:
    """How likely a session is to observe an object that is there.

    Per keyframe: ``q = q_frame[light] * s(range) * a(angle)`` with
    ``s = 1 / (1 + exp((r - r50) / (width_frac * r50)))``, ``r50 = range50_m[cls] *
    range_scale[light]`` (the range at which a frame finds the class half the time), and
    ``a = 1 - edge_loss * min(angle / half_fov, 1) ** 2`` (boxes at the image edge are often
    cut). A session observes the object when at least ``min_frames`` keyframes detect it
    (the clustering's ``min_samples``; keyframes taken as independent), and the pass is not
    lost as a whole (an occluder nobody detected, a pose error beyond the matching distance):
    ``p_pass = pass_max[cls] * P(at least min_frames of the keyframes detect it)``.

    Defaults (documented constants, docs/algorithm.md): ``q_frame`` day 0.9 (the simulator's
    oracle detects a visible object in 90 % of frames), dusk 0.8, night 0.6; ``r50`` the class's
    reliable range (``DEFAULT_RANGE_M``: where its box is still 2 px wide) scaled by 1.0, 0.8
    and 0.55 (headlights and street lights); ``pass_max`` 0.95.
    """

    q_frame: dict[str, float] = field(
        default_factory=lambda: {"day": 0.9, "dusk": 0.8, "night": 0.6})
    range_scale: dict[str, float] = field(
        default_factory=lambda: {"day": 1.0, "dusk": 0.8, "night": 0.55})
    range50_m: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_RANGE_M))
    width_frac: float = 0.15
    edge_loss: float = 0.3
    pass_max: dict[str, float] = field(default_factory=lambda: {c: 0.95 for c in CLASSES})
    p_false: float = 0.05

    def q(self, cls: str, range_m: float, off_axis_rad: float, half_fov_rad: float,
          light: str) -> float:
        """Probability that one keyframe detects the object (0..1)."""
        lit = light if light in self.q_frame else "day"
        r50 = self.range50_m.get(cls, 40.0) * self.range_scale.get(lit, 1.0)
        z = (range_m - r50) / max(self.width_frac * r50, 1e-6)
        s = 1.0 / (1.0 + math.exp(min(z, 700.0)))
        edge = min(abs(off_axis_rad) / max(half_fov_rad, 1e-6), 1.0)
        return self.q_frame[lit] * s * (1.0 - self.edge_loss * edge * edge)

    def p_pass(self, cls: str, p: Pass | None, min_frames: int = 3) -> float:
        """Probability that a session with this pass observes the object; with no pass
        (a session that matched an object it was not judged to face) ``pass_max``."""
        top = self.pass_max.get(cls, 0.95)
        if p is None:
            return top
        qs = [self.q(cls, r, a, p.half_fov_rad, p.light)
              for r, a in zip(p.range_m, p.off_axis_rad, strict=True)]
        return top * at_least(qs, min_frames)


def at_least(qs: list[float], m: int) -> float:
    """P(at least ``m`` successes) of independent trials with probabilities ``qs``
    (Poisson-binomial tail, by dynamic programming over the counts 0..m-1)."""
    if m <= 0:
        return 1.0
    below = [1.0] + [0.0] * (m - 1)  # below[j] = P(exactly j successes so far), j < m
    for q in qs:
        for j in range(m - 1, 0, -1):
            below[j] = below[j] * (1.0 - q) + below[j - 1] * q
        below[0] *= 1.0 - q
    return max(0.0, 1.0 - sum(below))


@dataclass(frozen=True, slots=True)
class ExistenceParams:
    """The belief's prior and delete threshold (log-odds), and the detection model.

    ``prior_logodds`` 2.0 (an object in the map exists with probability 0.88 before any
    session looks) and ``delete_below`` -2.5 (delete once below 0.076): two misses from close
    by in daylight (-2.9 each) delete, one does not; six misses at night from beyond the
    class's lit range barely move it; one detection (+2.9) after two close misses brings the
    object back."""

    prior_logodds: float = 2.0
    delete_below: float = -2.5
    model: DetectionModel = field(default_factory=DetectionModel)
    # fit the model's rates to the sessions themselves (hdmap.mapping.detection_fit) once a
    # light or class has this many passes of objects that are there; 0: use ``model`` as is
    fit_min_trials: int = 40


def clamp_p(p: float, eps: float = 1e-6) -> float:
    return min(max(p, eps), 1.0 - eps)


def miss_llr(cls: str, p: Pass | None, ep: ExistenceParams, min_frames: int = 3) -> float:
    """Log-likelihood ratio (exists : not) of a session that faced the object and missed it
    (<= 0: where ``p`` is below ``p_false`` a miss says nothing, it is never evidence for)."""
    pd = clamp_p(ep.model.p_pass(cls, p, min_frames))
    return min(0.0, math.log((1.0 - pd) / (1.0 - clamp_p(ep.model.p_false))))


def hit_llr(cls: str, p: Pass | None, ep: ExistenceParams, min_frames: int = 3) -> float:
    """Log-likelihood ratio of a session that observed the object (> 0 while p > p_false;
    never below 0: a detection is never evidence against)."""
    pd = clamp_p(ep.model.p_pass(cls, p, min_frames))
    return max(0.0, math.log(pd / clamp_p(ep.model.p_false)))


def belief(llr_sum: float, ep: ExistenceParams) -> float:
    """Log-odds that the object exists, from the sum of its passes' log-likelihood ratios."""
    return ep.prior_logodds + llr_sum


def exists(llr_sum: float, ep: ExistenceParams) -> bool:
    return belief(llr_sum, ep) >= ep.delete_below


def light_from_manifest(manifest: Mapping[str, object]) -> str:
    """The session's light from its bundle manifest (:func:`stated_light`), else ``day``."""
    return stated_light(manifest) or "day"


def stated_light(manifest: Mapping[str, object]) -> str | None:
    """``conditions.light`` (or the simulator's ``look.condition``) of a bundle manifest
    when it is one of day, dusk, night; else ``None``."""
    for key, sub in (("conditions", "light"), ("look", "condition")):
        block = manifest.get(key)
        if isinstance(block, Mapping):
            value = block.get(sub)
            if isinstance(value, str) and value in LIGHTS:
                return value
    return None
