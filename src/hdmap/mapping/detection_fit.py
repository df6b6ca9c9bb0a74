"""The existence estimate's detection model fitted to the sessions themselves.

:class:`hdmap.mapping.existence.DetectionModel`'s defaults are constants: 90 % of keyframes
find an object in daylight, 60 % at night within 55 % of the daylight range. Whether that is
true depends on the perception in use: the simulator's oracle loses nothing at night, a
learned detector loses more than that. Every session that faced a map object that is there
is a trial of the model: it observed the object or it did not. :func:`fit_detection_model`
picks, per light, the keyframe detection rate ``q_frame`` and the range scale that make the
trials most likely (a grid search over the Bernoulli log-likelihood), then per class the
pass ceiling ``pass_max``; a light or class with too few trials keeps its value.

Which objects are "there" is itself what the estimate decides, so :func:`hdmap.mapping.replay`
fits on the trials of the objects a first replay (with the model as given) kept, and replays
again with the fitted model (``ExistenceParams.fit_min_trials``; 0 turns the fit off).
Removed objects are a few per cent of a map: counting them as present would bias the rates
down by that much, not more.

Pure: passes and booleans in, a model out.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from hdmap.mapping.existence import LIGHTS, DetectionModel, Pass

F64 = NDArray[np.float64]

Q_GRID: tuple[float, ...] = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95)
SCALE_GRID: tuple[float, ...] = (0.4, 0.55, 0.7, 0.85, 1.0, 1.15, 1.3)
# at most the default 0.95: above it one close miss in daylight would delete (the prior and
# threshold are set so that it takes two, docs/algorithm.md)
PASS_MAX_GRID: tuple[float, ...] = (0.6, 0.7, 0.8, 0.85, 0.9, 0.95)
MIN_KNOWN = 5  # a rare class's passes of kept objects that its share is taken from
MAX_FRAMES = 120  # a pass's keyframes beyond this many (its farthest) add nothing to P(>= 3)


@dataclass(frozen=True, slots=True)
class Trial:
    """One session facing one map object that is there: the class, the pass, and whether
    the session observed it."""

    cls: str
    pass_: Pass
    observed: bool
    there: bool = True  # the object was kept by the replay the trials came from


def fit_detection_model(trials: Sequence[Trial], model: DetectionModel, min_frames: int = 3,
                        min_trials: int = 40, prior_trials: float = 10.0) -> DetectionModel:
    """``model`` with ``q_frame`` and ``range_scale`` of every light, and ``pass_max`` of
    every class, that has at least ``min_trials`` trials of objects that are there set to
    the grid values that maximise those trials' log-likelihood (``min_frames``: keyframes a
    session needs to observe an object, the clustering's ``min_samples``).

    Once the trials of objects that are there reach ``min_trials`` in all, a class with
    fewer (a landmark, a footbridge: a few in a city) has not shown how reliably it is seen
    while the others have: its ``pass_max`` becomes the share of its kept objects' trials
    observed (of all its trials, the objects judged gone included, when the kept ones have
    fewer than ``MIN_KNOWN``), shrunk towards the model's value as if that had been seen in
    ``prior_trials`` trials, and never above it. Two misses of the only landmark a street
    has then do not delete it; 15 sightings in 16 passes of a street's hydrants let two
    close misses of a removed one count almost fully. With fewer trials in all nothing is
    fitted and the model is returned as given."""
    there = [t for t in trials if t.there]
    if len(there) < min_trials:
        return model
    q_frame, scale = dict(model.q_frame), dict(model.range_scale)
    for light in LIGHTS:
        mine = [t for t in there if t.pass_.light == light]
        if len(mine) < min_trials:
            continue
        batch = _Batch(mine, model, min_frames)
        best = max((batch.loglik(q, s, None), q, s) for q in Q_GRID for s in SCALE_GRID)
        q_frame[light], scale[light] = best[1], best[2]
    fitted = replace(model, q_frame=q_frame, range_scale=scale)
    pass_max = dict(model.pass_max)
    for cls in sorted({t.cls for t in trials}):
        mine = [t for t in there if t.cls == cls]
        if len(mine) < min_trials:
            # few passes: the kept objects' share observed; almost none (the class's only
            # object was judged gone): the share of all its passes
            some = mine if len(mine) >= MIN_KNOWN else [t for t in trials if t.cls == cls]
            top = model.pass_max.get(cls, 0.95)
            seen = sum(t.observed for t in some)
            pass_max[cls] = min(top, (prior_trials * top + seen) / (prior_trials + len(some)))
            continue
        batch = _Batch(mine, fitted, min_frames)
        pass_max[cls] = max((batch.loglik(None, None, pm), pm) for pm in PASS_MAX_GRID)[1]
    return replace(fitted, pass_max=pass_max)


class _Batch:
    """Trials as padded arrays (trials x keyframes), so that a grid point costs a few array
    operations per keyframe column."""

    def __init__(self, trials: Sequence[Trial], model: DetectionModel, min_frames: int) -> None:
        self.model, self.m = model, min_frames
        n = len(trials)
        width = max(min(max(t.pass_.n_frames for t in trials), MAX_FRAMES), 1)
        self.range_m = np.full((n, width), np.inf)
        self.edge = np.zeros((n, width))
        for i, t in enumerate(trials):
            r = np.asarray(t.pass_.range_m, dtype=np.float64)
            a = np.abs(np.asarray(t.pass_.off_axis_rad, dtype=np.float64))
            keep = np.argsort(r, kind="stable")[:width]
            self.range_m[i, :len(keep)] = r[keep]
            e = np.minimum(a[keep] / max(t.pass_.half_fov_rad, 1e-6), 1.0)
            self.edge[i, :len(keep)] = 1.0 - model.edge_loss * e * e
        self.range50 = np.array([model.range50_m.get(t.cls, 40.0) for t in trials])[:, None]
        self.light = np.array([t.pass_.light if t.pass_.light in model.q_frame else "day"
                               for t in trials])
        self.pass_max = np.array([model.pass_max.get(t.cls, 0.95) for t in trials])
        self.observed = np.array([t.observed for t in trials], dtype=bool)

    def loglik(self, q: float | None, scale: float | None, pass_max: float | None) -> float:
        """Log-likelihood of the trials with ``q_frame``, ``range_scale`` (every trial's
        light) and ``pass_max`` replaced where given (``None``: the model's)."""
        qf = np.array([self.model.q_frame[x] for x in self.light]) if q is None else \
            np.full(len(self.light), q)
        sc = np.array([self.model.range_scale.get(x, 1.0) for x in self.light]) \
            if scale is None else np.full(len(self.light), scale)
        r50 = self.range50 * sc[:, None]
        z = np.minimum((self.range_m - r50) / np.maximum(self.model.width_frac * r50, 1e-6),
                       700.0)
        per_frame = qf[:, None] * self.edge / (1.0 + np.exp(z))
        top = self.pass_max if pass_max is None else np.full(len(self.light), pass_max)
        p = np.clip(top * _at_least(per_frame, self.m), 1e-6, 1.0 - 1e-6)
        return float(np.where(self.observed, np.log(p), np.log1p(-p)).sum())


def _at_least(q: F64, m: int) -> F64:
    """Row-wise P(at least ``m`` successes) of independent trials with probabilities ``q``
    (n, k): :func:`hdmap.mapping.existence.at_least` on every row at once."""
    if m <= 0:
        return np.ones(q.shape[0])
    below = np.zeros((q.shape[0], m))
    below[:, 0] = 1.0
    for col in q.T:
        c = col[:, None]
        below[:, 1:] = below[:, 1:] * (1.0 - c) + below[:, :-1] * c
        below[:, 0] *= 1.0 - col
    return np.maximum(0.0, 1.0 - below.sum(axis=1))
