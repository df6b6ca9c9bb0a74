"""Algorithm 1 (add / keep / delete) applied to one session: :func:`update`. The new
objects come from :mod:`hdmap.mapping.promote`; :func:`hdmap.mapping.derive.replay` derives
the map from every session's evidence in recording-time order."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import replace
from typing import Literal

import numpy as np

from hdmap.geo.geodesy import enu_from_geodetic, geodetic_from_enu
from hdmap.mapping.existence import Pass, exists, hit_llr, miss_llr
from hdmap.mapping.feedback import NO_FEEDBACK, Feedback
from hdmap.mapping.match import MapIndex, match
from hdmap.mapping.promote import ConfidenceFloor, Faced, SeenAmong, Unchanged, promote
from hdmap.mapping.types import (
    Candidate,
    MapDiff,
    MapObject,
    Observation,
    Params,
    phone_made,
)


def update(map_objects: Sequence[MapObject], candidates: Sequence[Candidate],
           observations: Sequence[Observation], visibility: Iterable[str] | Mapping[str, Pass],
           params: Params, session_id: str | None = None,
           faced: Faced | None = None, floor: ConfidenceFloor | None = None,
           feedback: Feedback = NO_FEEDBACK, seen_among: SeenAmong | None = None,
           moved_since: Sequence[tuple[float, float, float]] = ()) -> MapDiff:
    """Apply one session (``feedback``: reviewers' rejections, :mod:`hdmap.mapping.feedback`).
    ``visibility``: ids of map objects the session could have seen
    (for ``delete_rule="evidence"`` a mapping id -> :class:`Pass`, how it saw each; plain ids
    count as passes of unknown geometry, see :func:`hdmap.mapping.existence.miss_llr`).
    ``faced``, ``floor``: what the sessions so far say about a new cluster (:func:`promote`;
    ``replay`` gives them). ``moved_since``: where objects changed since the last step
    outside any step (a reviewer's decision, a replay next door: the incremental store keeps
    them), so that promote re-judges the pending clusters there.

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
                       floor, feedback, seen_among, objects, moved_since)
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
                   floor, feedback, seen_among, objects, moved_since)


def _finish(by_id: dict[str, MapObject], candidates: Sequence[Candidate],
            observations: Sequence[Observation], matched: Sequence[str | None],
            keeps: list[str], deletes: list[str], params: Params,
            faced: Faced | None = None, floor: ConfidenceFloor | None = None,
            feedback: Feedback = NO_FEEDBACK, seen_among: SeenAmong | None = None,
            before: Sequence[MapObject] = (),
            moved_since: Sequence[tuple[float, float, float]] = ()) -> MapDiff:
    fresh = [Candidate(o) for o, m in zip(observations, matched, strict=True)
             if m is None and not (params.skip_dynamic and o.cls == "dynamic_obstacle")]
    # with the floors frozen, promote re-judges only the clusters this step can have changed
    since = None if params.frozen_floors is None else Unchanged(
        frozenset(c.observation.obs_id for c in fresh),
        _moved(before, by_id) + tuple(moved_since))
    adds, remaining = promote(list(candidates) + fresh, params, list(by_id.values()), faced,
                              floor, feedback, seen_among, since)
    for a in adds:
        by_id[a.object_id] = a
    final = sorted(by_id.values(), key=lambda o: o.object_id)
    return MapDiff(adds=adds, deletes=sorted(deletes), keeps=sorted(set(keeps)), objects=final,
                   matched=list(matched),
                   candidates=remaining, counters={o.object_id: o.misses for o in final})


def _moved(before: Sequence[MapObject], after: dict[str, MapObject]
           ) -> tuple[tuple[float, float, float], ...]:
    """The positions, before and after, of the objects whose status or position changed."""
    out: list[tuple[float, float, float]] = []
    for o in before:
        a = after[o.object_id]
        if a.status != o.status or a.llh != o.llh:
            out.extend((o.llh, a.llh))
    return tuple(out)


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
