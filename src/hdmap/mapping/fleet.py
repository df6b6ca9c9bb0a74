"""The fleet's detection model and the sessions it quarantines, judged together.

:func:`judge_sessions` fits the detection model on the passes of the sessions it trusts
(:func:`hdmap.mapping.detection_fit.fit_detection_model`), checks every session against it
(:func:`hdmap.mapping.session_check.check_session`), and repeats without the sessions it
quarantined until the set settles: five blind sessions of ten pull the pooled rate down to
about half, which still leaves them far below it; once they are out, the fit is the good
sessions' and a half-blind session stands out too. Pure.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from hdmap.mapping.detection_fit import Trial, fit_detection_model
from hdmap.mapping.existence import DetectionModel, Pass
from hdmap.mapping.session_check import Faced, SessionCheck, check_session
from hdmap.mapping.types import MapObject, Params, SessionEvidence

MAX_ROUNDS = 4  # fit, check, drop the quarantined: the set settles in two or three


@dataclass(frozen=True, slots=True)
class SessionPass:
    """One pass recorded while replaying: which session faced which object (of which
    class), how, and whether it observed it."""

    session_id: str
    object_id: str
    cls: str
    pass_: Pass
    observed: bool


def fitted_model(passes: Sequence[SessionPass], there: set[str], params: Params,
                 skip: frozenset[str] = frozenset()) -> DetectionModel:
    """The model fitted to the passes of trusted sessions (``ExistenceParams.fit_min_trials``
    0: the model as given)."""
    ep = params.existence
    if ep.fit_min_trials <= 0:
        return ep.model
    return fit_detection_model([Trial(p.cls, p.pass_, p.observed, p.object_id in there)
                                for p in passes if p.session_id not in skip], ep.model,
                               min_trials=ep.fit_min_trials)


def judge_sessions(base: Sequence[MapObject], evidence: Sequence[SessionEvidence],
                   passes: Sequence[SessionPass], there: set[str], params: Params
                   ) -> tuple[DetectionModel, dict[str, SessionCheck]]:
    """The fitted model and every session's check (its passes of the surveyed objects in
    ``base``), after dropping the quarantined sessions from the fit until none changes."""
    survey_ids = {o.object_id for o in base}
    mine: dict[str, list[Faced]] = {e.session_id: [] for e in evidence}
    for p in passes:
        if p.object_id in survey_ids and p.session_id in mine:
            mine[p.session_id].append(Faced(p.cls, p.pass_, p.observed))
    skip: frozenset[str] = frozenset()
    model = fitted_model(passes, there, params)
    checks: dict[str, SessionCheck] = {}
    for _ in range(MAX_ROUNDS):
        checks = _check_all(evidence, mine, base, model, params)
        now = frozenset(s for s, c in checks.items() if c.quarantined)
        if now == skip:
            break
        skip = now
        model = fitted_model(passes, there, params, skip)
    return model, checks


def _check_all(evidence: Sequence[SessionEvidence], mine: Mapping[str, list[Faced]],
               base: Sequence[MapObject], model: DetectionModel,
               params: Params) -> dict[str, SessionCheck]:
    return {e.session_id: check_session(e.session_id, mine[e.session_id], e.observations,
                                        base, model, params.match_m, params.session_check,
                                        params.min_samples)
            for e in evidence}
