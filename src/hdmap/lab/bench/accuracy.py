"""The map-update accuracy benchmark (``hdmap bench accuracy``): simulate sessions over a
world whose changes are known, run the pipeline with oracle perception, and score the map.

Scores for K sessions (the first K, applied in recording order):
ADD precision / recall: new objects against the truly added ones (same class, within
``match_m`` horizontally, one-to-one, nearest first); DELETE precision / recall: deleted map
objects against the truly removed ones; KEEP accuracy: share of truly unchanged map objects
still active; position errors (horizontal, metres) of correctly added objects and of the
observations matched to kept objects.

Sessions needed (``curve``): after each session k = 1..K, how many of the true changes are
found (an added object paired with a true one; a removed object deleted) and how many false
deletes stand; ``first_found`` gives, per true change, the first k at which it was found.
Each session's light (day, dusk, night) comes from the simulator's truth and is stamped on
its evidence, as the pipeline does from a bundle manifest that states it.

Harder scenarios (``AccuracyOptions.scenario``, :data:`SCENARIOS`), each run on its own:
``night-rain`` (every session at night in the rain), ``canyon`` (deep urban canyon: a GNSS
multipath jump of 15-25 m every 20 s on average, 2-6 s long), ``crooked-mount`` (every
fourth session's phone turned 6-12 degrees in yaw and in roll beyond the usual few, which
its bundle does not say) and ``clock-offset`` (every fourth session's camera clock off by
200-400 ms, either way, with the manifest saying 0).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from hdmap.geo.geodesy import enu_from_geodetic
from hdmap.geo.level import LevelOptions
from hdmap.hashing import sha256_of
from hdmap.lab.bench.degraded import DegradedPerception, degraded_sessions, process_degraded
from hdmap.lab.bench.stages import CachedPerception, count_stages, lost_changes
from hdmap.lab.sim.drive import GnssModel
from hdmap.lab.sim.oracle import OracleNoise, OraclePerception
from hdmap.lab.sim.session import SimOptions, make_sessions
from hdmap.lab.sim.truth import load_cameras, load_world, map_objects
from hdmap.lab.sim.world import World, WorldSpec, build_world
from hdmap.lab.sim.write import SimResult, simulate
from hdmap.mapping.types import MapDiff, MapObject, Params, SessionEvidence
from hdmap.perception.onnx import REAL_DETECTOR_EVERY, RangingOptions, load_models, models_dir
from hdmap.pipeline.run import PipelineOptions, SessionResult
from hdmap.ports import Region
from hdmap.store.memory import MemoryMapStore

Progress = Callable[[str], None]

# scenario name -> the SimOptions fields it sets (hdmap bench accuracy --scenario)
SCENARIOS: dict[str, dict[str, Any]] = {
    "default": {},
    "night-rain": {"look": ("night", "rain")},
    "canyon": {"gnss": GnssModel(jump_rate_per_s=1 / 20, jump_m=(15.0, 25.0))},
    "crooked-mount": {"crooked_every": 4},
    "clock-offset": {"clock_offset_every": 4},
}


@dataclasses.dataclass(frozen=True, slots=True)
class AccuracyOptions:
    ks: tuple[int, ...] = (1, 3, 10)
    seed: int = 0
    duration_s: float = 120.0
    fps: float = 30.0
    rules: tuple[str, ...] = ("visible", "region")  # hdmap bench accuracy: also "evidence"
    align: bool = True
    level: bool = True  # PipelineOptions.level: accelerometer levelling of the attitude
    upright: bool = True  # onnx: turn rolled frames level before detection
    noise: OracleNoise = dataclasses.field(default_factory=OracleNoise)
    match_m: float = 2.0  # scoring: an added object must lie this close to a true one
    # "oracle" (from the truth, no pixels) or "onnx": rendered frames through the models in
    # ``models`` (hdmap.perception.onnx.load_models; the repository's models/ by default)
    perception: str = "oracle"
    models: Path | None = None
    scenario: str = "default"  # a key of SCENARIOS
    degraded: str = "none"  # a key of hdmap.lab.bench.degraded.DEGRADED: bad sessions mixed in


def run(opts: AccuracyOptions, workdir: Path | None = None,
        progress: Progress | None = None) -> dict[str, Any]:
    """Simulate (without rendering) into ``workdir`` (a temporary directory by default) and
    score; returns ``{"rows": [...], "setup": {...}}``."""
    if workdir is None:
        with tempfile.TemporaryDirectory(prefix="hdmap-bench-") as tmp:
            return run(opts, Path(tmp), progress)
    k_max = max(opts.ks)
    onnx = opts.perception == "onnx"
    if opts.scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {opts.scenario!r}: one of {', '.join(SCENARIOS)}")
    sim = SimOptions(sessions=k_max, seed=opts.seed, fps=opts.fps, duration_s=opts.duration_s,
                     render=onnx, train_every=0, **SCENARIOS[opts.scenario])
    if progress:
        progress(f"simulating {k_max} sessions of {opts.duration_s:g} s"
                 + (" (rendering)" if onnx else ""))
    result = _simulated(workdir, sim, WorldSpec(seed=opts.seed))
    world = load_world(workdir)
    oracle = OraclePerception(world, load_cameras(workdir), opts.noise, seed=opts.seed)
    # each session is perceived once; the other rules reuse its detections
    ranging = RangingOptions(upright_min_roll_deg=RangingOptions().upright_min_roll_deg
                             if opts.upright else None)
    port = CachedPerception(load_models(opts.models, ranging=ranging) if onnx else oracle,
                            disk=workdir / "perceived" if onnx else None,
                            key=_perception_key(opts, ranging) if onnx else "")
    lost: dict[str, dict[str, dict[str, str]]] = {}
    ordered = sorted(result.sessions, key=lambda s: s.t0_ns)
    bundles = [result.bundle(s) for s in ordered]
    kinds = degraded_sessions(opts.degraded, [s.session_id for s in ordered])
    perceiver = DegradedPerception(port, kinds) if kinds else port
    light = {s.session_id: s.look.condition for s in result.sessions}
    rows: list[dict[str, Any]] = []
    curve: list[dict[str, Any]] = []
    first_found: dict[str, dict[str, int | None]] = {}
    false_adds: dict[str, list[dict[str, Any]]] = {}
    false_deletes: dict[str, list[dict[str, Any]]] = {}
    for rule in opts.rules:
        pipe = PipelineOptions(params=Params(delete_rule=rule),  # type: ignore[arg-type]
                               align=opts.align, level=LevelOptions() if opts.level else None)
        store = LitMemoryStore(map_objects(workdir / "truth" / "hdmap_before.geojson"), light)
        done: list[SessionResult] = []
        first: dict[str, int | None] = dict.fromkeys(
            sorted(set(world.added) | set(world.removed)))
        for i, b in enumerate(bundles, start=1):
            if progress:
                progress(f"rule {rule}: session {i}/{k_max}")
            kind = kinds.get(ordered[i - 1].session_id)
            if kind != "absent":
                done.append(process_degraded(b, perceiver, store, pipe, kind))
            final = store.all_objects()
            found = changes_found(world, final, opts.match_m)
            for cid in found:
                if first.get(cid, 0) is None:
                    first[cid] = i
            curve.append({"k": i, "delete_rule": rule,
                          "adds_found": len(found & set(world.added)),
                          "deletes_found": len(found & set(world.removed)),
                          "false_deletes": _false_deletes(world, final)})
            if i in opts.ks:
                rows.append({"k": i, "delete_rule": rule, "scenario": opts.scenario,
                             "degraded": opts.degraded, "quarantined": {
                                 sid: c.code for sid, c in done[-1].checks.items()
                                 if c.quarantined},
                             "checks": {sid: c.to_dict() for sid, c in
                                        sorted(done[-1].checks.items())},
                             **score(world, final, done, opts.match_m)})
        first_found[rule] = first
        false_adds[rule] = explain_false_adds(world, store.all_objects(), opts.match_m)
        false_deletes[rule] = false_delete_ids(world, store.all_objects())
        if onnx:
            if progress:
                progress(f"rule {rule}: where the missed changes were lost")
            lost[rule] = lost_changes(world, oracle, port.seen,
                                      [o for r in done for o in r.observations],
                                      store.all_objects(), changes_found(
                                          world, store.all_objects(), opts.match_m),
                                      pipe.params)
    extra: dict[str, Any] = {"lost": lost, "lost_counts": {
        r: count_stages(v) for r, v in lost.items()}} if onnx else {}
    return {"rows": rows, "curve": curve, "first_found": first_found,
            "false_adds": false_adds, "false_deletes": false_deletes, **extra, "setup": {
        "perception": opts.perception, "scenario": opts.scenario,
        "degraded": opts.degraded, "degraded_sessions": dict(sorted(kinds.items())),
        "sessions": [{"session_id": x.session_id, "light": x.look.condition,
                      "weather": x.look.weather, "mount_yaw_deg": x.phone.yaw_deg,
                      "mount_roll_deg": x.phone.roll_deg,
                      "clock_offset_ms": x.clock_offset_ns / 1e6}
                     for x in sorted(result.sessions, key=lambda x: x.t0_ns)],
        "seed": opts.seed, "duration_s": opts.duration_s, "fps": opts.fps,
        "align": opts.align, "level": opts.level, "upright": opts.upright,
        "noise": dataclasses.asdict(opts.noise),
        "world": dataclasses.asdict(world.spec), "objects_before": len(world.before),
        "added": len(world.added), "removed": len(world.removed),
        "light": dict(sorted(light.items()))}}


def _simulated(workdir: Path, sim: SimOptions, spec: WorldSpec) -> SimResult:
    """The simulation in ``workdir``: made once, and reused by a later run with the same
    options (rendering 10 drives takes minutes; the simulator gives the same bytes for the
    same options, so a stamp of them is enough)."""
    stamp = workdir / "sim-options.json"
    key = json.dumps({"sim": dataclasses.asdict(sim), "world": dataclasses.asdict(spec),
                      "version": SIM_STAMP_VERSION}, sort_keys=True, default=str)
    if stamp.exists() and stamp.read_text() == key and (workdir / "truth").exists():
        world = build_world(spec)
        return SimResult(workdir, world, make_sessions(world, sim))
    for sub in ("bundles", "truth"):
        shutil.rmtree(workdir / sub, ignore_errors=True)
    result = simulate(workdir, sim, spec)
    stamp.write_text(key)
    return result


def _perception_key(opts: AccuracyOptions, ranging: RangingOptions) -> str:
    """What the learned detections depend on: the model files, the ranging options and
    whether the poses were levelled (plane ranging uses the attitude)."""
    mdir = opts.models or models_dir()
    digests = [sha256_of(p) for p in sorted(mdir.glob("*/model.onnx"))]
    doc = json.dumps({"models": digests, "ranging": dataclasses.asdict(ranging),
                      "level": opts.level, "version": SIM_STAMP_VERSION,
                      "real_every": REAL_DETECTOR_EVERY}, sort_keys=True,
                     default=lambda x: sorted(x) if isinstance(x, (set, frozenset)) else str(x))
    return hashlib.sha256(doc.encode()).hexdigest()[:16]


SIM_STAMP_VERSION = 3  # bump when the simulator's output changes for the same options


class LitMemoryStore(MemoryMapStore):
    """The benchmark's map store: stamps each session's light (from the simulator's truth;
    the simulated manifests do not state it) on its evidence before applying it."""

    def __init__(self, survey: Sequence[MapObject], light: Mapping[str, str]) -> None:
        super().__init__(survey)
        self.light = dict(light)

    def apply(self, evidence: SessionEvidence, region: Region, params: Params,
              dry_run: bool = False) -> MapDiff:
        lit = self.light.get(evidence.session_id)
        if lit is not None and evidence.views is not None:
            evidence = dataclasses.replace(
                evidence, views=dataclasses.replace(evidence.views, light=lit))
        return super().apply(evidence, region, params, dry_run)


def changes_found(world: World, final: Sequence[MapObject], match_m: float) -> set[str]:
    """Ids of the true changes the map holds: truly added objects paired (one-to-one, same
    class, within ``match_m``) with a new active object, and truly removed objects deleted."""
    origin = np.array(world.origin_llh)
    base = {lm.object_id for lm in world.before}
    added = set(world.added)
    truth_added = [lm for lm in world.after if lm.object_id in added]
    new = [o for o in final if o.object_id not in base and o.status == "active"]
    pairs = match_pairs(new, truth_added, origin, match_m)
    deleted = {o.object_id for o in final if o.object_id in base and o.status == "deleted"}
    return {truth_added[j].object_id for _, j, _ in pairs} | (deleted & set(world.removed))


def explain_false_adds(world: World, final: Sequence[MapObject],
                       match_m: float) -> list[dict[str, Any]]:
    """Each added object that no added truth object explains within ``match_m``: its class,
    support, and how far (horizontally, m) the nearest true object of its class is (any,
    surveyed or added: a duplicate of a real object placed off) and the nearest object of
    any class (a real object taken for another class), so a false add can be told apart
    from a duplicate or a misclassification."""
    origin = np.array(world.origin_llh)
    base = {lm.object_id for lm in world.before}
    added = {a for a in world.added}
    truth_added = [lm for lm in world.after if lm.object_id in added]
    new = [o for o in final if o.object_id not in base and o.status == "active"]
    explained = {i for i, _, _ in match_pairs(new, truth_added, origin, match_m)}
    out: list[dict[str, Any]] = []
    pts = np.array([lm.box.centre[:2] for lm in world.after]) if world.after else np.empty(
        (0, 2))
    cls = np.array([lm.cls for lm in world.after])
    for i, o in enumerate(new):
        if i in explained:
            continue
        p = enu_from_geodetic(np.array([o.llh]), origin)[0, :2]
        d = np.linalg.norm(pts - p, axis=1) if len(pts) else np.empty(0)
        same = d[cls == o.cls] if len(d) else d
        out.append({"object_id": o.object_id, "cls": o.cls, "support": o.support,
                    "nearest_same_class_m": round(float(same.min()), 2) if len(same) else None,
                    "nearest_any_m": round(float(d.min()), 2) if len(d) else None,
                    "nearest_any_cls": str(cls[int(np.argmin(d))]) if len(d) else None})
    return out


def false_delete_ids(world: World, final: Sequence[MapObject]) -> list[dict[str, Any]]:
    """The objects deleted although they still stand: id, class, the sessions that saw it."""
    base, removed = {lm.object_id for lm in world.before}, set(world.removed)
    return [{"object_id": o.object_id, "cls": o.cls, "seen_by": len(o.seen_by)}
            for o in final if o.object_id in base and o.object_id not in removed
            and o.status == "deleted"]


def _false_deletes(world: World, final: Sequence[MapObject]) -> int:
    return len(false_delete_ids(world, final))


def sessions_needed(first: Mapping[str, int | None], ids: set[str],
                    ks: Sequence[int]) -> list[int]:
    """For each k in ``ks``, how many of the changes ``ids`` were first found by session k."""
    return [sum(1 for c in ids if first.get(c) is not None and (first[c] or 0) <= k)
            for k in ks]


def score(world: World, final: Sequence[MapObject], results: Sequence[SessionResult],
          match_m: float) -> dict[str, float | int | None]:
    origin = np.array(world.origin_llh)
    base = {lm.object_id for lm in world.before}
    removed, added = set(world.removed), {a for a in world.added}
    truth_added = [lm for lm in world.after if lm.object_id in added]
    new = [o for o in final if o.object_id not in base and o.status == "active"]
    err_add = [d for _, _, d in match_pairs(new, truth_added, origin, match_m)]
    tp_add = len(err_add)
    deleted = {o.object_id for o in final if o.object_id in base and o.status == "deleted"}
    unchanged = base - removed
    kept = {o.object_id for o in final if o.object_id in unchanged and o.status == "active"}
    obs_err = _observation_errors(world, results, origin)
    return {
        "add_precision": _ratio(tp_add, len(new)), "add_recall": _ratio(tp_add, len(added)),
        "delete_precision": _ratio(len(deleted & removed), len(deleted)),
        "delete_recall": _ratio(len(deleted & removed), len(removed)),
        "keep_accuracy": _ratio(len(kept), len(unchanged)),
        "add_pos_err_median_m": _q(err_add, 50), "add_pos_err_p95_m": _q(err_add, 95),
        "obs_pos_err_median_m": _q(obs_err, 50), "obs_pos_err_p95_m": _q(obs_err, 95),
        "n_added": len(new), "n_deleted": len(deleted), "n_false_deletes":
            len(deleted - removed), "n_observations": int(sum(len(r.observations)
                                                              for r in results)),
    }


def match_pairs(pred: Sequence[MapObject], truth: Sequence[Any], origin: np.ndarray,
               radius: float) -> list[tuple[int, int, float]]:
    """Greedy one-to-one pairing, nearest first, same class, horizontal distance:
    (index in ``pred``, index in ``truth``, distance m)."""
    if not pred or not truth:
        return []
    p = enu_from_geodetic(np.array([o.llh for o in pred]), origin)[:, :2]
    t = np.array([lm.box.centre[:2] for lm in truth])
    d = np.linalg.norm(p[:, None] - t[None], axis=2)
    same = np.array([[o.cls == lm.cls for lm in truth] for o in pred])
    d = np.where(same, d, np.inf)
    out: list[tuple[int, int, float]] = []
    while np.isfinite(d).any():
        i, j = np.unravel_index(np.argmin(d), d.shape)
        if d[i, j] > radius:
            break
        out.append((int(i), int(j), float(d[i, j])))
        d[i, :] = np.inf
        d[:, j] = np.inf
    return out


def _observation_errors(world: World, results: Sequence[SessionResult],
                        origin: np.ndarray) -> list[float]:
    """Each observation's horizontal distance to the nearest true object of its class."""
    obs = [o for r in results for o in r.observations]
    if not obs:
        return []
    errs: list[float] = []
    enu = enu_from_geodetic(np.array([o.llh for o in obs]), origin)[:, :2]
    cls = np.array([o.cls for o in obs])
    for name in sorted(set(cls.tolist())):
        pts = np.array([lm.box.centre[:2] for lm in world.after if lm.cls == name])
        if not len(pts):
            continue
        d, _ = cKDTree(pts).query(enu[cls == name])
        errs += [float(x) for x in d if x < 10.0]
    return errs


def _ratio(a: int, b: int) -> float | None:
    return round(a / b, 4) if b else None


def _q(v: Sequence[float], q: float) -> float | None:
    return round(float(np.percentile(v, q)), 3) if len(v) else None
