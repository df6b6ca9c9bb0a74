"""The map from every session's evidence: :func:`replay` folds
:func:`hdmap.mapping.update.update` over the sessions in recording-time order (after the
detection model's fit and the session check); :func:`incremental_step` is its last step
made on the stored state."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace

from hdmap.mapping.existence import DetectionModel, Pass
from hdmap.mapping.feedback import NO_FEEDBACK, Feedback
from hdmap.mapping.fleet import SessionPass, fitted_model, judge_sessions
from hdmap.mapping.promote import ConfidenceFloor, Faced, SeenAmong, confidence_floor
from hdmap.mapping.session_check import Faced as FacedPass
from hdmap.mapping.session_check import SessionCheck, check_session
from hdmap.mapping.types import (
    Candidate,
    MapDiff,
    MapObject,
    Params,
    SessionEvidence,
    phone_made,
)
from hdmap.mapping.update import update
from hdmap.mapping.visible import visible_ids, visible_passes


def _facing(objects: Sequence[MapObject], ev: SessionEvidence,
            params: Params) -> Iterable[str] | Mapping[str, Pass]:
    """The objects a session faced: ids for the count rules, passes for "evidence"."""
    if params.delete_rule != "evidence":
        return ev.visible_ids if ev.views is None else visible_ids(objects, ev.views, params)
    if ev.views is not None:
        return visible_passes(objects, ev.views, params)
    return ev.passes if ev.passes else ev.visible_ids


def replay(base: Sequence[MapObject], evidence: Iterable[SessionEvidence],
           params: Params, feedback: Feedback = NO_FEEDBACK,
           matched_out: dict[str, list[tuple[str, float]]] | None = None) -> MapDiff:
    """The map after every session's evidence, applied in recording-time order (ties by
    session id), each session once; a session with ``views`` is judged against the map as it
    stands when its turn comes (objects added by earlier sessions can collect its misses).
    The result depends on the set of sessions only, not on the order they arrived in.
    Under the evidence rule every session is first checked against the surveyed objects it
    faced (:func:`hdmap.mapping.fleet.judge_sessions`); a quarantined one contributes
    nothing (``MapDiff.checks`` says which and why). ``feedback``: the reviewers'
    rejections (:mod:`hdmap.mapping.feedback`). ``matched_out`` given, it receives per
    session applied the (class, mean confidence) of its observations matched to surveyed
    objects (what ``floor`` is made of; the incremental apply keeps them).
    The diff is against ``base``: adds are new active objects,
    deletes the base objects now deleted, keeps the base objects still active and seen."""
    unique: dict[str, SessionEvidence] = {}
    for ev in evidence:
        unique.setdefault(ev.session_id, ev)
    ordered = sorted(unique.values(), key=lambda e: (e.t_ns, e.session_id))
    ep = params.existence
    checks: dict[str, SessionCheck] = {}
    skip: frozenset[str] = frozenset()
    if params.delete_rule == "evidence" and (ep.fit_min_trials > 0
                                              or params.session_check.enabled):
        model, checks = _fit_and_judge(base, ordered, params, feedback)
        skip = frozenset(s for s, c in checks.items() if c.quarantined)
        params = replace(params, existence=replace(ep, model=model))
    objects, candidates = _replay_steps(base, ordered, params, None, skip, feedback,
                                        matched_out)
    base_ids = {o.object_id for o in base}
    return MapDiff(
        adds=[o for o in objects if o.object_id not in base_ids and o.status == "active"],
        deletes=sorted(o.object_id for o in objects
                       if o.object_id in base_ids and o.status == "deleted"),
        keeps=sorted(o.object_id for o in objects
                     if o.object_id in base_ids and o.status == "active" and o.support > 0),
        objects=objects, candidates=candidates,
        counters={o.object_id: o.misses for o in objects}, checks=checks)


def _replay_steps(base: Sequence[MapObject], ordered: Sequence[SessionEvidence],
                  params: Params, passes: list[SessionPass] | None,
                  skip: frozenset[str] = frozenset(), feedback: Feedback = NO_FEEDBACK,
                  matched_out: dict[str, list[tuple[str, float]]] | None = None
                  ) -> tuple[list[MapObject], list[Candidate]]:
    """Apply ``ordered`` evidence one session at a time, leaving out the sessions in
    ``skip`` (quarantined); with ``passes``, record every pass of the evidence rule."""
    objects: list[MapObject] = list(base)
    candidates: list[Candidate] = []
    so_far: list[SessionEvidence] = []
    confidences: dict[str, list[float]] = {}

    def faced(cls: str, llh: tuple[float, float, float]) -> set[str]:
        return {e.session_id for e in so_far if faces(e, cls, llh, params)}

    def floor(cls: str) -> float | None:
        if params.frozen_floors is not None:
            return params.frozen_floors.get(cls)
        return confidence_floor(confidences.get(cls, []), params)

    for ev in ordered:
        if ev.session_id in skip:
            continue
        so_far.append(ev)
        seen = _facing(objects, ev, params)
        step = update(objects, candidates, ev.observations, seen, params,
                      session_id=ev.session_id, faced=faced, floor=floor, feedback=feedback)
        mine = matched_confidences(ev, step)
        for c, conf in mine:
            confidences.setdefault(c, []).append(conf)
        if matched_out is not None:
            matched_out[ev.session_id] = mine
        if passes is not None and step.applied:
            passes.extend(session_passes(objects, ev.session_id, seen, step))
        objects, candidates = step.objects, step.candidates
    return objects, candidates


def _fit_and_judge(base: Sequence[MapObject], ordered: Sequence[SessionEvidence],
                   params: Params, feedback: Feedback = NO_FEEDBACK,
                   matched_out: dict[str, list[tuple[str, float]]] | None = None
                   ) -> tuple[DetectionModel, dict[str, SessionCheck]]:
    """Replay's first pass: the detection model fitted to the passes and every session's
    check, the fit repeated without the quarantined sessions' misses (``matched_out``: the
    matched confidences of the pass the model is fitted to)."""
    passes: list[SessionPass] = []
    matched: dict[str, list[tuple[str, float]]] = {}
    first, _ = _replay_steps(base, ordered, params, passes, feedback=feedback,
                             matched_out=matched)
    there = {o.object_id for o in first if o.status == "active"}
    model, checks = judge_sessions(base, ordered, passes, there, params)
    skip = frozenset(s for s, c in checks.items() if c.quarantined)
    if skip:  # what is there, and the fit, without the quarantined sessions' misses
        passes = []
        matched = {}
        first, _ = _replay_steps(base, ordered, params, passes, skip, feedback, matched)
        model = fitted_model(passes, {o.object_id for o in first
                                      if o.status == "active"}, params)
    if matched_out is not None:
        matched_out.update(matched)
    return model, checks


def fit_model(base: Sequence[MapObject], evidence: Iterable[SessionEvidence],
              params: Params, feedback: Feedback = NO_FEEDBACK) -> DetectionModel:
    """The detection model :func:`replay` would fit to this evidence (``params``' model when
    the rule is not "evidence" or the fit is off)."""
    ep = params.existence
    if params.delete_rule != "evidence" or not (ep.fit_min_trials > 0
                                                 or params.session_check.enabled):
        return ep.model
    unique: dict[str, SessionEvidence] = {}
    for ev in evidence:
        unique.setdefault(ev.session_id, ev)
    ordered = sorted(unique.values(), key=lambda e: (e.t_ns, e.session_id))
    return _fit_and_judge(base, ordered, params, feedback)[0]


def fit_state(base: Sequence[MapObject], evidence: Iterable[SessionEvidence],
              params: Params, feedback: Feedback = NO_FEEDBACK
              ) -> tuple[DetectionModel, dict[str, float]]:
    """What the incremental apply freezes: the detection model :func:`replay` would fit to
    this evidence (as :func:`fit_model`) and ``promote``'s confidence floor per class from
    the matched confidences of all of it (the floor a replay reaches at its end)."""
    ep = params.existence
    unique: dict[str, SessionEvidence] = {}
    for ev in evidence:
        unique.setdefault(ev.session_id, ev)
    ordered = sorted(unique.values(), key=lambda e: (e.t_ns, e.session_id))
    matched: dict[str, list[tuple[str, float]]] = {}
    if params.delete_rule != "evidence" or not (ep.fit_min_trials > 0
                                                 or params.session_check.enabled):
        model = ep.model
        _replay_steps(base, ordered, params, None, feedback=feedback, matched_out=matched)
    else:
        model = _fit_and_judge(base, ordered, params, feedback, matched)[0]
    by_cls: dict[str, list[float]] = {}
    for ev in ordered:
        for cls, conf in matched.get(ev.session_id, []):
            by_cls.setdefault(cls, []).append(conf)
    floors = {c: f for c, v in sorted(by_cls.items())
              if (f := confidence_floor(v, params)) is not None}
    return model, floors


def frozen(params: Params, model: DetectionModel,
           floors: Mapping[str, float] | None = None) -> Params:
    """``params`` with the detection model fixed to ``model`` (no fit at apply time) and,
    given, ``promote``'s confidence floors fixed to ``floors`` (a class absent: no floor)."""
    return replace(params, existence=replace(params.existence, model=model,
                                             fit_min_trials=0),
                   frozen_floors=params.frozen_floors if floors is None else dict(floors))


def faces(ev: SessionEvidence, cls: str, llh: tuple[float, float, float],
          params: Params) -> bool:
    """Whether a session's views faced a point for an object of class ``cls``."""
    return ev.views is not None and bool(
        visible_ids([MapObject("probe", cls, llh)], ev.views, params))


def matched_confidences(ev: SessionEvidence, step: MapDiff) -> list[tuple[str, float]]:
    """(class, mean confidence) of a session's observations matched to surveyed objects."""
    return [(o.cls, o.mean_confidence)
            for o, m in zip(ev.observations, step.matched, strict=False)
            if m is not None and not phone_made(m)]


def session_passes(objects: Sequence[MapObject], sid: str,
                   seen: Iterable[str] | Mapping[str, Pass], step: MapDiff
                   ) -> list[SessionPass]:
    """The passes of the evidence rule one step made (``seen`` from :func:`_facing`)."""
    if not isinstance(seen, Mapping):
        return []
    cls = {o.object_id: o.cls for o in objects}
    kept = set(step.keeps)
    return [SessionPass(sid, oid, cls[oid], p, oid in kept)
            for oid, p in seen.items() if isinstance(p, Pass) and oid in cls]


@dataclass(frozen=True, slots=True)
class IncrementalStep:
    """One session applied on top of the stored state (:func:`incremental_step`): the step
    (``diff``; empty when quarantined), its check, and its matched confidences."""

    diff: MapDiff
    check: SessionCheck | None
    matched: list[tuple[str, float]]

    @property
    def quarantined(self) -> bool:
        return self.check is not None and self.check.quarantined


def incremental_step(objects: Sequence[MapObject], candidates: Sequence[Candidate],
                     survey: Sequence[MapObject], ev: SessionEvidence, params: Params,
                     faced_before: Faced, floor: ConfidenceFloor,
                     feedback: Feedback = NO_FEEDBACK, seen_among: SeenAmong | None = None,
                     moved_since: Sequence[tuple[float, float, float]] = ()
                     ) -> IncrementalStep:
    """What :func:`replay` does for its last session, given the state the earlier ones left:
    ``objects`` and ``candidates`` (of the session's region), the surveyed objects there
    (``survey``, for the session check), ``faced_before`` (the earlier, not quarantined
    sessions that faced a point) and ``floor``. ``params`` hold the model frozen
    (:func:`frozen`); ``moved_since``: where objects changed outside the steps since
    (:func:`hdmap.mapping.update.update`). Under the evidence rule the session is checked
    against the model from its passes of surveyed objects, as replay's first pass does;
    quarantined, it changes nothing. Pure."""
    sid = ev.session_id

    def faced(cls: str, llh: tuple[float, float, float]) -> set[str]:
        return faced_before(cls, llh) | ({sid} if faces(ev, cls, llh, params) else set())

    seen = _facing(objects, ev, params)
    step = update(objects, candidates, ev.observations, seen, params, session_id=sid,
                  faced=faced, floor=floor, feedback=feedback, seen_among=seen_among,
                  moved_since=moved_since)
    check = None
    if params.delete_rule == "evidence" and step.applied:
        survey_ids = {o.object_id for o in survey}
        mine = [FacedPass(p.cls, p.pass_, p.observed)
                for p in session_passes(objects, sid, seen, step)
                if p.object_id in survey_ids]
        check = check_session(sid, mine, ev.observations, survey, params.existence.model,
                              params.match_m, params.session_check, params.min_samples)
        if check.quarantined:
            objs = list(objects)
            return IncrementalStep(
                MapDiff(objects=objs, candidates=list(candidates),
                        counters={o.object_id: o.misses for o in objs}), check, [])
    return IncrementalStep(step, check, matched_confidences(ev, step))
