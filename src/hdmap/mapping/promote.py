"""New objects from the candidates of every session so far: :func:`promote` (clustered
across sessions, with the guards that keep a cluster pending) and the confidence floor."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from hdmap.geo.geodesy import enu_from_geodetic, geodetic_from_enu
from hdmap.mapping.feedback import NO_FEEDBACK, Feedback
from hdmap.mapping.match import MapIndex
from hdmap.mapping.types import (
    ADDED_PREFIX,
    FLAT_CLASSES,
    Candidate,
    MapObject,
    Params,
)

# which sessions so far faced a point: (class, llh) -> session ids (promote's facing share)
Faced = Callable[[str, tuple[float, float, float]], set[str]]
# the confidence below which a cluster of a class does not look like that class (or None)
ConfidenceFloor = Callable[[str], float | None]
# which of these sessions saw an object, as stored (beside its ``seen_by`` in hand; the
# incremental apply reads objects without their stored sets: promote's duplicate guard)
SeenAmong = Callable[[str, set[str]], set[str]]
MARGIN_M = 1.0  # beyond a guard's radius, for the skip's distance test (never too close)


@dataclass(frozen=True, slots=True)
class Unchanged:
    """What changed since the last ``promote`` over the same pending pile, for a step whose
    judgement of the other clusters cannot have changed (:func:`promote`'s ``since``): the
    ids of the observations that are new candidates (``fresh``) and the positions, before
    and after, of the objects whose status or position the step changed (``moved``)."""

    fresh: frozenset[str]
    moved: tuple[tuple[float, float, float], ...]


def promote(candidates: Sequence[Candidate], params: Params,
            objects: Sequence[MapObject] = (), faced: Faced | None = None,
            floor: ConfidenceFloor | None = None, feedback: Feedback = NO_FEEDBACK,
            seen_among: SeenAmong | None = None, since: Unchanged | None = None
            ) -> tuple[list[MapObject], list[Candidate]]:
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
      parked car called a hydrant).

    ``since`` given (the floors are frozen and the feedback the same as at the last call,
    whose kept candidates are ``candidates`` less ``since.fresh``), a cluster with no fresh
    member and no moved object within reach of its guards is kept pending unjudged: it was
    kept last time and nothing it is judged by can have let it through since (its sessions
    are the same; a guard's objects only gained sessions it does not hold or appeared; the
    sessions that faced it only grew, which lowers its share). The same partition and the
    same adds as judging it, at the cost of the clusters the step touched."""
    if not candidates:
        return [], []
    origin = np.array(candidates[0].observation.llh)
    guard = MapIndex([o for o in objects if o.status == "active"], origin, params.horizontal)
    moved = None if since is None or not since.moved else enu_from_geodetic(
        np.array(since.moved, dtype=np.float64), origin)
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
            if since is not None and _unchanged(members, mean, moved, cls, params, since):
                keep.extend(members)
                continue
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


def guard_reach_m(params: Params, cls: str) -> float:
    """How far from a change of an object a pending cluster of class ``cls`` can be and
    still be judged differently for it: the class's duplicate radius (same-class objects),
    the co-location one (other classes), plus :data:`MARGIN_M`. As the radius is the
    class's own, it bounds an object of ``cls`` changing too (the incremental store)."""
    return max(params.duplicate_radius(cls), params.colocated_m) + MARGIN_M


def _unchanged(members: Sequence[Candidate], mean: np.ndarray, moved: np.ndarray | None,
               cls: str, params: Params, since: Unchanged) -> bool:
    """Whether a cluster was judged with the same outcome at the last call (``since``)."""
    if any(c.observation.obs_id in since.fresh for c in members):
        return False
    if moved is None:
        return True
    reach = guard_reach_m(params, cls)
    d = np.linalg.norm(moved[:, :2] - mean[:2], axis=1)  # horizontal: never less than 3-D
    return bool(np.all(d > reach))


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


def confidence_floor(seen: Sequence[float], params: Params) -> float | None:
    """``promote``'s confidence floor from the matched observations' confidences of a class."""
    if params.add_min_confidence_matches <= 0 or len(seen) < \
            params.add_min_confidence_matches:
        return None
    return float(np.percentile(seen, params.add_confidence_percentile))
