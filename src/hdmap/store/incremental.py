"""The incremental apply (``Params.apply_mode = "incremental"``) and the periodic refit.

A store keeps, beside the objects (with their existence log-odds) and the pending
candidates, what :func:`hdmap.mapping.derive.replay` would otherwise rebuild from every
session: the detection model in use and ``promote``'s confidence floor per class (frozen:
the ``model`` and ``floors`` entries of the engine state, fitted together; a floor that
followed the sessions so far would differ between the fast path, which sees the sessions
of one region, and the replay, which sees all and re-judges every pending cluster at every
session), per session whether the session check quarantined it (its matched confidences
are kept too, no longer read), and its region and views (which sessions faced a point).
Applying a session then goes one of two ways, inside the store's transaction:

* fast: the session is the latest in recording time of all sessions touching its region
  (``(t_ns, session_id)`` after theirs) and the reviewers' rejections are those of the last
  apply: :func:`hdmap.mapping.derive.incremental_step` on the objects and candidates of its
  region with the frozen model: O(objects it faced), not O(sessions so far);
* otherwise (a late session, changed feedback, no model yet): the closure of its region is
  replayed from scratch as :mod:`hdmap.store.apply` does, but with the frozen model (the
  fit runs only when there is none yet), and the per-session state is rewritten.

Either way the map equals a replay from scratch of the same sessions with the frozen model
and floors (within one closure; ``docs/persistence.md`` says where the two can part).
:func:`refit` fits the model and floors to all stored evidence and, only if a parameter
moved by more than a tolerance, stores them and replays the store; it runs as its own task
(:mod:`hdmap.service.refit`: after every ``refit_every`` fast applies, :func:`refit_due`, or
on a Celery beat schedule), never inside an apply.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any, Protocol, runtime_checkable

from hdmap.mapping.derive import (
    faces,
    fit_state,
    frozen,
    incremental_step,
    replay,
)
from hdmap.mapping.existence import DetectionModel
from hdmap.mapping.feedback import Feedback, Rejection
from hdmap.mapping.promote import guard_reach_m
from hdmap.mapping.session_check import SessionCheck
from hdmap.mapping.types import Candidate, MapDiff, MapObject, Params, SessionEvidence, ViewTrack
from hdmap.ports import Region
from hdmap.store.apply import EvidenceTx, Revision, closure, outcome

MODEL_KEY = "model"
FLOORS_KEY = "floors"  # promote's confidence floor per class, fitted with the model
REJECTIONS_KEY = "rejections"
SINCE_REFIT_KEY = "applies_since_refit"
# where objects changed that a pending cluster beyond the change's step may not have been
# re-judged for: {key: [lat, lon, h, cls]} (promote's skip, hdmap.mapping.promote.Unchanged)
DIRTY_KEY = "promote_dirty"
CLUSTER_MARGIN_M = 25.0  # beyond the largest matching distance (10 m) twice over


@runtime_checkable
class IncrementalTx(EvidenceTx, Protocol):
    """What a store provides for the incremental apply, inside one transaction."""

    def lock(self, region: Region) -> None: ...

    def latest_session(self, region: Region) -> tuple[int, str] | None: ...

    def region_candidates(self, region: Region) -> list[Candidate]: ...

    def objects_among(self, region: Region, sessions: set[str]) -> list[MapObject]: ...

    def seen_among(self, object_id: str, sessions: set[str]) -> set[str]: ...

    def engine_state(self, key: str) -> str | None: ...

    def set_engine_state(self, key: str, value: str) -> None: ...

    def sessions_around(self, lat: float, lon: float, exclude: str,
                        after: tuple[int, str] | None = None
                        ) -> list[tuple[str, ViewTrack]]: ...

    def facing_cached(self, key: str) -> tuple[set[str], tuple[int, str]] | None: ...

    def set_facing_cache(self, key: str, sessions: set[str], upto: tuple[int, str]) -> None: ...

    def clear_facing_cache(self) -> None: ...

    def save_session_state(self, session_id: str, quarantined: bool,
                           matched: Sequence[tuple[str, float]]) -> None: ...

    def evidence_extent(self) -> Region | None: ...

    def write_state(self, region: Region, objects: list[MapObject],
                    candidates: list[Candidate], revision: Revision,
                    changed: set[str] | None = None) -> None: ...


def grown(r: Region, margin_m: float) -> Region:
    """``r`` with ``margin_m`` more on every side."""
    return r.union(Region.around(r.min_lat, r.min_lon, margin_m)).union(
        Region.around(r.max_lat, r.max_lon, margin_m))


def model_json(m: DetectionModel) -> str:
    return json.dumps(asdict(m), sort_keys=True)


def model_from(s: str) -> DetectionModel:
    return DetectionModel(**json.loads(s))


@dataclass(frozen=True, slots=True)
class FrozenState:
    """What every apply uses until the next refit: the detection model and ``promote``'s
    confidence floor per class (a class absent: none), both fitted to the sessions so far
    (:func:`hdmap.mapping.derive.fit_state`)."""

    model: DetectionModel
    floors: dict[str, float]

    def params(self, params: Params) -> Params:
        return frozen(params, self.model, self.floors)


def stored_state(tx: IncrementalTx) -> FrozenState | None:
    m, f = tx.engine_state(MODEL_KEY), tx.engine_state(FLOORS_KEY)
    return None if m is None or f is None else FrozenState(model_from(m), json.loads(f))


def store_state(tx: IncrementalTx, state: FrozenState) -> None:
    tx.set_engine_state(MODEL_KEY, model_json(state.model))
    tx.set_engine_state(FLOORS_KEY, json.dumps(state.floors, sort_keys=True))


def fitted_state(survey: list[MapObject], evidences: list[SessionEvidence], params: Params,
                 feedback: Feedback) -> FrozenState:
    return FrozenState(*fit_state(survey, evidences, params, feedback))


def state_change(a: FrozenState, b: FrozenState) -> float:
    """The largest absolute difference between two states' parameters (a floor only one
    of them has: infinite)."""
    floors = [abs(a.floors.get(c, float("inf")) - b.floors.get(c, float("-inf")))
              for c in sorted(set(a.floors) | set(b.floors))]
    return max([model_change(a.model, b.model), *floors])


def model_change(a: DetectionModel, b: DetectionModel) -> float:
    """The largest absolute difference between two models' parameters."""

    def leaves(x: Any, y: Any) -> list[float]:
        if isinstance(x, dict) and isinstance(y, dict):
            return [v for k in sorted(set(x) | set(y))
                    for v in leaves(x.get(k, float("inf")), y.get(k, float("-inf")))]
        return [abs(float(x) - float(y))]

    return max(leaves(asdict(a), asdict(b)), default=0.0)


def rejections_key(rejections: Sequence[Rejection]) -> str:
    """A fingerprint of the reviewers' standing rejections (order-free)."""
    rows = sorted(json.dumps([r.object_id, r.action, r.cls, list(r.llh), sorted(r.sessions)])
                  for r in rejections)
    return hashlib.sha256("\n".join(rows).encode()).hexdigest()


Dirty = dict[str, list[Any]]  # key -> [lat, lon, h, cls]


def dirty_points(tx: IncrementalTx) -> Dirty:
    """The places where objects changed outside the view of the step that changed them (a
    reviewer's decision, a replay's or a fast step's edge): a later fast step whose work
    area reaches one re-judges the pending clusters there (``moved_since``), and forgets it
    once its area holds every cluster the change can reach."""
    raw = tx.engine_state(DIRTY_KEY)
    return {} if raw is None else dict(json.loads(raw))


def mark_dirty(tx: IncrementalTx, changed: Sequence[tuple[str, MapObject]]) -> None:
    """Add ``(key, object)`` places to the dirty points (a store's review calls this)."""
    if not changed:
        return
    dirty = dirty_points(tx)
    for key, o in changed:
        dirty[key] = _place(o)
    tx.set_engine_state(DIRTY_KEY, json.dumps(dirty, sort_keys=True))


def _place(o: MapObject) -> list[Any]:
    return [o.llh[0], o.llh[1], o.llh[2], o.cls]


def _inside(area: Region, v: Sequence[Any], params: Params) -> bool:
    d = Region.around(float(v[0]), float(v[1]), guard_reach_m(params, str(v[3])))
    return (area.min_lat <= d.min_lat and d.max_lat <= area.max_lat
            and area.min_lon <= d.min_lon and d.max_lon <= area.max_lon)


def _touches(area: Region, v: Sequence[Any], params: Params) -> bool:
    return area.intersects(Region.around(float(v[0]), float(v[1]),
                                         guard_reach_m(params, str(v[3]))))


def _changed_places(before: Sequence[MapObject], after: Sequence[MapObject]
                    ) -> list[tuple[str, MapObject]]:
    """The objects whose status or position changed, at their places before and after."""
    was = {o.object_id: o for o in before}
    out: list[tuple[str, MapObject]] = []
    for o in after:
        b = was.get(o.object_id)
        if b is None or b.status != o.status or b.llh != o.llh:
            out.append((f"{o.object_id} after", o))
            if b is not None:
                out.append((f"{o.object_id} before", b))
    return out


def _settle_dirty(tx: IncrementalTx, dirty: Dirty, area: Region, params: Params,
                  changed: list[tuple[str, MapObject]]) -> None:
    """After a step over ``area``: forget the points whose reach it held, add the step's own
    changes whose reach it did not; written only when something moved."""
    new = {k: v for k, v in dirty.items() if not _inside(area, v, params)}
    for key, o in changed:
        v = _place(o)
        if not _inside(area, v, params):
            new[key] = v
    if new != dirty:
        tx.set_engine_state(DIRTY_KEY, json.dumps(new, sort_keys=True))


def apply_incremental(tx: IncrementalTx, evidence: SessionEvidence, region: Region,
                      params: Params) -> MapDiff:
    """Apply one session (the caller checked it is new): the fast step when it is the latest
    in its region, the closure replay with the frozen model otherwise."""
    sid = evidence.session_id
    tx.lock(region)
    latest = tx.latest_session(region)
    rejections = tx.rejections()
    fingerprint = rejections_key(rejections)
    state = stored_state(tx)
    fast = state is not None and tx.engine_state(REJECTIONS_KEY) == fingerprint and (
        latest is None or latest < (evidence.t_ns, sid))
    tx.save_evidence(evidence, region)
    feedback = Feedback.of(rejections)
    if state is None or not fast:
        tx.set_engine_state(REJECTIONS_KEY, fingerprint)
        return replay_closure(tx, region, params, feedback, state, sid, evidence.t_ns)
    fp = state.params(params)

    def faced_before(cls: str, llh: tuple[float, float, float]) -> set[str]:
        """The earlier sessions that faced the point: kept per (class, point) with the
        latest session it covers, so that a pending cluster whose members did not change
        tests only the sessions applied since."""
        key = f"{cls} {llh[0]!r} {llh[1]!r} {llh[2]!r}"
        hit = tx.facing_cached(key)
        known, after = (set(), None) if hit is None else hit
        out = known | {s for s, v in tx.sessions_around(llh[0], llh[1], sid, after)
                       if faces(SessionEvidence(s, 0, (), views=v), cls, llh, fp)}
        if latest is not None:
            tx.set_facing_cache(key, out, latest)
        return out

    def floor(cls: str) -> float | None:  # frozen with the model: nothing to read
        return state.floors.get(cls)

    # objects and candidates a little beyond the region: a pending cluster at its edge is
    # clustered with its members outside, as the closure's replay does
    work = grown(region, CLUSTER_MARGIN_M)
    tx.lock(work)
    candidates = tx.region_candidates(work)
    # the objects without their stored session sets (this session is new to all of them;
    # the step only adds to the sets and the store appends what it added); promote's
    # duplicate guard asks the store which of a cluster's sessions saw an object near it
    objects = tx.objects_among(work, {sid})
    dirty = dirty_points(tx)
    moved = [(float(v[0]), float(v[1]), float(v[2])) for v in dirty.values()
             if _touches(work, v, fp)]
    step = incremental_step(objects, candidates, tx.survey_objects(region),
                            evidence, fp, faced_before, floor, feedback, tx.seen_among, moved)
    _settle_dirty(tx, dirty, work, fp, _changed_places(objects, step.diff.objects))
    tx.save_session_state(sid, step.quarantined, step.matched)
    diff = step.diff
    checks = {} if step.check is None else {sid: step.check}
    out = _write(tx, work, objects, diff.objects, diff.candidates, sid, evidence.t_ns,
                 checks, only_changed=True)
    if params.refit_every > 0:  # counted here; the refit is a task of its own (refit_due)
        since = int(tx.engine_state(SINCE_REFIT_KEY) or 0) + 1
        tx.set_engine_state(SINCE_REFIT_KEY, str(since))
    return out


def replay_closure(tx: IncrementalTx, region: Region, params: Params, feedback: Feedback,
                   state: FrozenState | None, sid: str, t_ns: int) -> MapDiff:
    """Replay the closure of ``region`` with ``state`` frozen (fitted first when None, and
    stored; a store that kept a model but no floors keeps its model), rewrite its
    per-session state, and record the revision of session ``sid``."""
    area, evidences = closure(tx, region)
    tx.lock(area)
    tx.clear_facing_cache()  # the sessions quarantined may change
    survey = tx.survey_objects(area)
    if state is None:
        state = fitted_state(survey, evidences, params, feedback)
        kept = tx.engine_state(MODEL_KEY)
        if kept is not None:
            state = FrozenState(model_from(kept), state.floors)
        store_state(tx, state)
    matched: dict[str, list[tuple[str, float]]] = {}
    before = tx.current_objects(area)
    derived = replay(survey, evidences, state.params(params), feedback, matched)
    _settle_dirty(tx, dirty_points(tx), area, state.params(params),
                  _changed_places(before, derived.objects))
    for ev in evidences:
        check = derived.checks.get(ev.session_id)
        tx.save_session_state(ev.session_id, check is not None and check.quarantined,
                              matched.get(ev.session_id, []))
    return _write(tx, area, before, derived.objects, derived.candidates, sid, t_ns,
                  derived.checks)


def _write(tx: IncrementalTx, area: Region, before_objects: list[MapObject],
           objects: list[MapObject], candidates: list[Candidate], sid: str, t_ns: int,
           checks: dict[str, SessionCheck], only_changed: bool = False) -> MapDiff:
    diff, revision = outcome(before_objects, objects, candidates, sid, t_ns, checks)
    # the fast path writes back only the objects it changed (an object never leaves the map)
    before = {o.object_id: o for o in before_objects}
    changed = {o.object_id for o in objects
               if before.get(o.object_id) != o} if only_changed else None
    tx.write_state(area, objects, candidates, revision, changed)
    return diff


@dataclass(frozen=True, slots=True)
class RefitResult:
    """What :func:`refit` did: the largest parameter change, and whether it replayed."""

    change: float
    replayed: bool
    sessions: int


def refit_due(tx: IncrementalTx, params: Params) -> bool:
    """Whether ``params.refit_every`` fast applies (or more) ran since the last refit."""
    return params.refit_every > 0 and int(
        tx.engine_state(SINCE_REFIT_KEY) or 0) >= params.refit_every


def refit(tx: IncrementalTx, params: Params, tolerance: float) -> RefitResult:
    """Fit the detection model to all stored evidence (as a full replay would); when no
    model is stored yet or a parameter moved by more than ``tolerance``, store the new model
    and replay the store with it. The revision of a replay is recorded as session ``refit-<ns>``."""
    extent = tx.evidence_extent()
    tx.set_engine_state(SINCE_REFIT_KEY, "0")
    if extent is None:
        return RefitResult(0.0, False, 0)
    tx.lock(extent)
    area, evidences = closure(tx, extent)
    feedback = Feedback.of(tx.rejections())
    state = fitted_state(tx.survey_objects(area), evidences, params, feedback)
    stored = stored_state(tx)
    change = float("inf") if stored is None else state_change(stored, state)
    if change <= tolerance:
        return RefitResult(change, False, len(evidences))
    store_state(tx, state)
    tx.set_engine_state(REJECTIONS_KEY, rejections_key(tx.rejections()))
    last = max(evidences, key=lambda e: (e.t_ns, e.session_id))
    replay_closure(tx, area, params, feedback, state, f"refit-{time.time_ns()}",
                   last.t_ns)
    return RefitResult(change, True, len(evidences))


def replay_from_scratch(tx: IncrementalTx, params: Params) -> MapDiff:
    """What a replay of every stored session from the surveyed objects gives with the stored
    (frozen) model, or the model a full replay fits when none is stored; writes nothing."""
    extent = tx.evidence_extent()
    if extent is None:
        return MapDiff(objects=tx.survey_objects(Region(-90.0, -180.0, 90.0, 180.0)))
    area, evidences = closure(tx, extent)
    feedback = Feedback.of(tx.rejections())
    survey = tx.survey_objects(area)
    state = stored_state(tx) or fitted_state(survey, evidences, params, feedback)
    return replay(survey, evidences, state.params(params), feedback)


def map_differences(a: Sequence[MapObject], b: Sequence[MapObject],
                    tol: float = 1e-9) -> list[str]:
    """Object-for-object differences between two maps (ids, class, status, sessions,
    counts exactly; positions in degrees / metres and log-odds within ``tol``)."""
    da, db = {o.object_id: o for o in a}, {o.object_id: o for o in b}
    out = [f"{k}: only in the first" for k in sorted(set(da) - set(db))]
    out += [f"{k}: only in the second" for k in sorted(set(db) - set(da))]
    for k in sorted(set(da) & set(db)):
        x, y = da[k], db[k]
        exact = [f for f in ("cls", "status", "first_seen_ns", "last_seen_ns", "support",
                             "misses", "seen_by", "missed_by")
                 if getattr(x, f) != getattr(y, f)]
        if max(abs(p - q) for p, q in zip(x.llh, y.llh, strict=True)) > tol:
            exact.append("llh")
        if abs(x.existence_llr - y.existence_llr) > tol:
            exact.append("existence_llr")
        if exact:
            out.append(f"{k}: {', '.join(exact)} differ")
    return out
