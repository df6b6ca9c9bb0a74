"""Algorithm 1 (add / keep / delete), applied one session at a time, and :func:`replay`,
which derives the map from every session's evidence in recording-time order."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from hdmap.geo.geodesy import enu_from_geodetic, geodetic_from_enu
from hdmap.mapping.existence import DetectionModel, Pass, exists, hit_llr, miss_llr
from hdmap.mapping.feedback import NO_FEEDBACK, Feedback
from hdmap.mapping.fleet import SessionPass, fitted_model, judge_sessions
from hdmap.mapping.match import MapIndex, match
from hdmap.mapping.session_check import Faced as FacedPass
from hdmap.mapping.session_check import SessionCheck, check_session
from hdmap.mapping.types import (
    ADDED_PREFIX,
    FLAT_CLASSES,
    Candidate,
    MapDiff,
    MapObject,
    Observation,
    Params,
    SessionEvidence,
    phone_made,
)
from hdmap.mapping.visible import visible_ids, visible_passes

# which sessions so far faced a point: (class, llh) -> session ids (promote's facing share)
Faced = Callable[[str, tuple[float, float, float]], set[str]]
# the confidence below which a cluster of a class does not look like that class (or None)
ConfidenceFloor = Callable[[str], float | None]
# which of these sessions saw an object, as stored (beside its ``seen_by`` in hand; the
# incremental apply reads objects without their stored sets: promote's duplicate guard)
SeenAmong = Callable[[str, set[str]], set[str]]


def update(map_objects: Sequence[MapObject], candidates: Sequence[Candidate],
           observations: Sequence[Observation], visibility: Iterable[str] | Mapping[str, Pass],
           params: Params, session_id: str | None = None,
           faced: Faced | None = None, floor: ConfidenceFloor | None = None,
           feedback: Feedback = NO_FEEDBACK, seen_among: SeenAmong | None = None) -> MapDiff:
    """Apply one session (``feedback``: reviewers' rejections, :mod:`hdmap.mapping.feedback`).
    ``visibility``: ids of map objects the session could have seen
    (for ``delete_rule="evidence"`` a mapping id -> :class:`Pass`, how it saw each; plain ids
    count as passes of unknown geometry, see :func:`hdmap.mapping.existence.miss_llr`).
    ``faced``, ``floor``: what the sessions so far say about a new cluster (:func:`promote`;
    ``replay`` gives them).

    Idempotent: a session already applied (its id is in an object's ``seen_by``/``missed_by``
    or among the candidates) changes nothing and returns ``applied=False``.
    """
    sid = session_id or (observations[0].session_id if observations else "")
    objects = list(map_objects)
    if sid and _already_applied(sid, objects, candidates):
        return MapDiff(objects=objects, candidates=list(candidates),
                       counters={o.object_id: o.misses for o in objects}, applied=False)
    evidence = params.delete_rule == "evidence"
    # under the existence estimate a deleted object can still be matched: seen again, it is back
    index = MapIndex([replace(o, status="active") if evidence and o.status == "deleted" else o
                      for o in objects], _origin(objects, observations), params.horizontal)
    matched = match(observations, index, params)
    by_id = {o.object_id: o for o in objects}
    keeps: list[str] = []
    for obs, oid in zip(observations, matched, strict=True):
        if oid is None:
            continue
        keeps.append(oid)
        by_id[oid] = _seen(by_id[oid], obs, sid, params)
    seen_ids = set(keeps)
    if evidence:
        passes = visibility if isinstance(visibility, Mapping) else dict.fromkeys(visibility)
        gone = _existence_step(by_id, seen_ids, passes, sid, params,
                               _twins_seen(index, seen_ids, passes, params), feedback)
        return _finish(by_id, candidates, observations, matched, keeps, gone, params, faced,
                       floor, feedback, seen_among)
    region = params.delete_rule == "region"
    looked_at = set(visibility)
    deletes: list[str] = []
    for oid, obj in list(by_id.items()):
        if obj.status != "active" or oid in seen_ids or not (region or oid in looked_at) \
                or feedback.ignores_miss(oid, sid):
            continue
        misses = obj.misses + 1
        deleted = misses > params.deleting_threshold
        by_id[oid] = replace(obj, misses=misses, missed_by=obj.missed_by | {sid},
                             status="deleted" if deleted else "active")
        if deleted:
            deletes.append(oid)
    return _finish(by_id, candidates, observations, matched, keeps, deletes, params, faced,
                   floor, feedback, seen_among)


def _finish(by_id: dict[str, MapObject], candidates: Sequence[Candidate],
            observations: Sequence[Observation], matched: Sequence[str | None],
            keeps: list[str], deletes: list[str], params: Params,
            faced: Faced | None = None, floor: ConfidenceFloor | None = None,
            feedback: Feedback = NO_FEEDBACK, seen_among: SeenAmong | None = None) -> MapDiff:
    new_cands = list(candidates) + [
        Candidate(o) for o, m in zip(observations, matched, strict=True)
        if m is None and not (params.skip_dynamic and o.cls == "dynamic_obstacle")]
    adds, remaining = promote(new_cands, params, list(by_id.values()), faced, floor, feedback,
                              seen_among)
    for a in adds:
        by_id[a.object_id] = a
    final = sorted(by_id.values(), key=lambda o: o.object_id)
    return MapDiff(adds=adds, deletes=sorted(deletes), keeps=sorted(set(keeps)), objects=final,
                   matched=list(matched),
                   candidates=remaining, counters={o.object_id: o.misses for o in final})


def _existence_step(by_id: dict[str, MapObject], seen_ids: set[str],
                    passes: Mapping[str, Pass | None], sid: str, params: Params,
                    ambiguous: set[str], feedback: Feedback = NO_FEEDBACK) -> list[str]:
    """Delete rule "evidence": every object the session observed gains its detection's
    log-likelihood ratio, every other object it faced loses its miss's (except the
    ``ambiguous`` ones, see :func:`_twins_seen`); an object is deleted while its belief is
    below the threshold and active again once it is not. Updates ``by_id`` in place; returns
    the ids this session deleted."""
    ep = params.existence
    deletes: list[str] = []
    for oid in sorted(seen_ids | set(passes)):
        obj = by_id.get(oid)
        if obj is None or oid in ambiguous or (
                oid not in seen_ids and feedback.ignores_miss(oid, sid)):
            continue
        mf = params.min_samples.get(obj.cls, 3)
        if oid in seen_ids:
            llr = obj.existence_llr + hit_llr(obj.cls, passes.get(oid), ep, mf)
            obj = replace(obj, existence_llr=llr)
        else:
            llr = obj.existence_llr + miss_llr(obj.cls, passes[oid], ep, mf)
            obj = replace(obj, existence_llr=llr, misses=obj.misses + 1,
                          missed_by=obj.missed_by | {sid})
        status: Literal["active", "deleted"] = "active" if exists(
            llr + feedback.bonus_llr(oid), ep) else "deleted"
        if status == "deleted" and obj.status == "active":
            deletes.append(oid)
        by_id[oid] = replace(obj, status=status)
    return deletes


def _twins_seen(index: MapIndex, seen_ids: set[str], passes: Mapping[str, Pass | None],
                params: Params) -> set[str]:
    """Faced, unseen objects with a same-class object the session did see within the class's
    clustering distance ``eps_m``: one session cannot tell the two apart (its detections of
    both form one cluster, matched to one of them), so its miss of the other says nothing."""
    out: set[str] = set()
    for cls, ix in index.by_class.items():
        row = {str(i): r for r, i in enumerate(ix.ids)}
        cls_eps = params.eps_m.get(cls, 1.5)
        for oid in passes:
            r = row.get(oid)
            if r is None or oid in seen_ids:
                continue
            near = ix.tree.query_ball_point(ix.enu[r, :index.dims], r=cls_eps)
            if any(str(ix.ids[j]) in seen_ids for j in near if j != r):
                out.add(oid)
    return out


def _already_applied(sid: str, objects: Sequence[MapObject],
                     candidates: Sequence[Candidate]) -> bool:
    return any(sid in o.seen_by or sid in o.missed_by for o in objects) or any(
        c.observation.session_id == sid for c in candidates)


def _origin(objects: Sequence[MapObject], observations: Sequence[Observation]) -> np.ndarray:
    if observations:
        return np.array(observations[0].llh)
    return np.array(objects[0].llh) if objects else np.zeros(3)


def _seen(obj: MapObject, obs: Observation, sid: str, params: Params) -> MapObject:
    if sid in obj.seen_by:
        return obj
    llh = obj.llh
    if params.refine_position or (params.refine_added and phone_made(obj.object_id)):
        w = obj.support
        enu = enu_from_geodetic(np.array(obs.llh), np.array(obj.llh))
        lat, lon, h = geodetic_from_enu(enu / (w + 1), np.array(obj.llh))
        llh = (float(lat), float(lon), float(h))
    return replace(
        obj, llh=llh, support=obj.support + 1, seen_by=obj.seen_by | {sid},
        misses=0 if params.reset_misses_on_match else obj.misses,
        last_seen_ns=max(obj.last_seen_ns or obs.t_ns, obs.t_ns),
        first_seen_ns=obj.first_seen_ns if obj.first_seen_ns is not None else obs.t_ns)


def promote(candidates: Sequence[Candidate], params: Params,
            objects: Sequence[MapObject] = (), faced: Faced | None = None,
            floor: ConfidenceFloor | None = None, feedback: Feedback = NO_FEEDBACK,
            seen_among: SeenAmong | None = None) -> tuple[list[MapObject], list[Candidate]]:
    """Cluster the candidates across sessions (per class, DBSCAN with the class's matching
    distance, one sample suffices); a cluster supported by more than ``adding_threshold``
    distinct sessions becomes a new object at the frame-count-weighted mean position.
    Four guards keep a cluster pending:

    * duplicate: within ``duplicate_factor`` x the matching distance (``duplicate_m`` for
      some classes) of an active same-class object that most of the cluster's sessions did
      *not* match: that object seen with a large error, not a new one;
    * another class: within ``colocated_m`` of an active object of another standing class:
      two solids cannot share a place, so it is that object called by this class (a true
      replacement is added once the old object is deleted);
    * facing share: ``faced(cls, llh)`` (the sessions so far that faced the point) given,
      fewer than ``add_min_share`` of the sessions that faced it or observed it observed
      it: an error that some passes repeat (a far range, a ghost), not an object;
    * confidence: ``floor(cls)`` given, the median of its observations' mean confidence below
      it: it does not look like the objects of its class the sessions matched (a part of a
      parked car called a hydrant)."""
    if not candidates:
        return [], []
    origin = np.array(candidates[0].observation.llh)
    guard = MapIndex([o for o in objects if o.status == "active"], origin, params.horizontal)
    adds: list[MapObject] = []
    keep: list[Candidate] = []
    by_cls: dict[str, list[Candidate]] = {}
    for c in candidates:
        by_cls.setdefault(c.observation.cls, []).append(c)
    for cls in sorted(by_cls):
        group = sorted(by_cls[cls], key=lambda c: c.observation.obs_id)
        enu = enu_from_geodetic(np.array([c.observation.llh for c in group]), origin)
        dims = 2 if params.horizontal else 3
        labels = linked(enu[:, :dims], params.match_radius(cls))
        for k in sorted(set(labels.tolist())):
            members = [c for c, lab in zip(group, labels, strict=True) if lab == k]
            sessions = {c.observation.session_id for c in members}
            if len(sessions) <= params.adding_threshold:
                keep.extend(members)
                continue
            w = np.array([c.observation.n_frames for c in members], dtype=np.float64)
            mean = (enu[labels == k] * w[:, None]).sum(axis=0) / w.sum()
            if _duplicate(guard, cls, mean, sessions, objects, params, seen_among) or _other_class(
                    guard, cls, mean, params) or feedback.suppresses(
                    cls, mean, origin, sessions, params.match_radius(cls),
                    params.adding_threshold):
                keep.extend(members)
                continue
            low = None if floor is None else floor(cls)
            if low is not None and float(np.median(
                    [c.observation.mean_confidence for c in members])) < low:
                keep.extend(members)
                continue
            lat, lon, h = geodetic_from_enu(mean, origin)
            if faced is not None and params.add_min_share > 0:
                facing = faced(cls, (float(lat), float(lon), float(h))) | sessions
                if len(sessions) < params.add_min_share * len(facing):
                    keep.extend(members)
                    continue
            times = [c.observation.t_ns for c in members]
            adds.append(MapObject(
                object_id=ADDED_PREFIX + members[0].observation.obs_id, cls=cls,
                llh=(float(lat), float(lon), float(h)), first_seen_ns=min(times),
                last_seen_ns=max(times), support=len(sessions), seen_by=frozenset(sessions)))
    return adds, keep


def linked(points: np.ndarray, eps_m: float) -> np.ndarray:
    """Cluster labels of DBSCAN with ``min_samples=1`` (every point a core point): the
    connected components of the graph joining points at most ``eps_m`` apart (the same
    partition; a k-d tree instead of scikit-learn, whose per-call overhead of tens of ms
    dominated an incremental apply)."""
    n = len(points)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    pairs = cKDTree(points).query_pairs(eps_m, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return np.asarray(connected_components(graph, directed=False)[1], dtype=np.int64)


def _duplicate(guard: MapIndex, cls: str, mean: np.ndarray, sessions: set[str],
               objects: Sequence[MapObject], params: Params,
               seen_among: SeenAmong | None = None) -> bool:
    ix = guard.by_class.get(cls)
    if ix is None:
        return False
    near = ix.tree.query_ball_point(mean[:guard.dims], r=params.duplicate_radius(cls))
    by_id = {o.object_id: o for o in objects}
    for j in near:
        obj = by_id[str(ix.ids[j])]
        seen = obj.seen_by if seen_among is None else obj.seen_by | seen_among(
            obj.object_id, sessions)
        if len(seen & sessions) < 0.5 * len(sessions):
            return True
    return False


def _other_class(guard: MapIndex, cls: str, mean: np.ndarray, params: Params) -> bool:
    if params.colocated_m <= 0 or cls in FLAT_CLASSES:
        return False
    for other, ix in guard.by_class.items():
        if other == cls or other in FLAT_CLASSES:
            continue
        if ix.tree.query_ball_point(mean[:guard.dims], r=params.colocated_m):
            return True
    return False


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


def confidence_floor(seen: Sequence[float], params: Params) -> float | None:
    """``promote``'s confidence floor from the matched observations' confidences of a class."""
    if params.add_min_confidence_matches <= 0 or len(seen) < \
            params.add_min_confidence_matches:
        return None
    return float(np.percentile(seen, params.add_confidence_percentile))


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
                     feedback: Feedback = NO_FEEDBACK, seen_among: SeenAmong | None = None
                     ) -> IncrementalStep:
    """What :func:`replay` does for its last session, given the state the earlier ones left:
    ``objects`` and ``candidates`` (of the session's region), the surveyed objects there
    (``survey``, for the session check), ``faced_before`` (the earlier, not quarantined
    sessions that faced a point) and ``floor``. ``params`` hold the model frozen
    (:func:`frozen`). Under the evidence rule the session is checked against the model from
    its passes of surveyed objects, as replay's first pass does; quarantined, it changes
    nothing. Pure."""
    sid = ev.session_id

    def faced(cls: str, llh: tuple[float, float, float]) -> set[str]:
        return faced_before(cls, llh) | ({sid} if faces(ev, cls, llh, params) else set())

    seen = _facing(objects, ev, params)
    step = update(objects, candidates, ev.observations, seen, params, session_id=sid,
                  faced=faced, floor=floor, feedback=feedback, seen_among=seen_among)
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
