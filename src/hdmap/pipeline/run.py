"""The one pipeline function, called by the CLI, the workers and the benchmarks:

bundle -> frame poses -> keyframes -> detections with depth -> located detections ->
per-session observations -> (map-aided bias correction) -> map update -> diff,
against a :class:`hdmap.ports.MapStore`, with a :class:`hdmap.ports.Perception` plugged in
(the simulator's oracle now, the ONNX models later; the pipeline does not change).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from hdmap.bundle.model import Session
from hdmap.bundle.open import ReadOptions
from hdmap.bundle.validate import read_session_warned
from hdmap.errors import BundleError, Problem
from hdmap.geo.geodesy import enu_from_geodetic, geodetic_from_enu
from hdmap.geo.level import LevelOptions
from hdmap.geo.projection import locate, undistort_pixels
from hdmap.geo.rotations import rot_z
from hdmap.geo.sun import light_at
from hdmap.mapping.align import Alignment, AlignParams, align_session
from hdmap.mapping.cluster import cluster_session
from hdmap.mapping.existence import stated_light
from hdmap.mapping.session_check import SessionCheck
from hdmap.mapping.types import FLAT_CLASSES, Observation, Params, SessionEvidence, ViewTrack
from hdmap.pipeline.evidence import EvidenceOptions, EvidenceSet, collect_evidence
from hdmap.pipeline.evidence_budget import bundle_bytes, fit_budget
from hdmap.pipeline.gates import GateLimits, gate_located
from hdmap.pipeline.poses import frame_poses
from hdmap.ports import Detections, FramePoses, MapStore, Perception, Region

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class PipelineOptions:
    read: ReadOptions = field(default_factory=ReadOptions)
    params: Params = field(default_factory=Params)
    keyframe_every_s: float = 0.1  # process a frame at most this often ...
    keyframe_every_m: float = 1.0  # ... and only after the camera moved this far
    min_confidence: float = 0.3
    depth_range_m: tuple[float, float] = (0.2, 80.0)  # where depth is trusted at all
    max_range_m: float = 40.0  # locate only detections this close: errors grow with range
    max_h_acc_m: float = 8.0  # drop frames whose GNSS reports worse accuracy
    region_margin_m: float = 100.0
    align: bool = True
    align_params: AlignParams = field(default_factory=AlignParams)
    # level the attitude with the accelerometer and GNSS velocity (hdmap.geo.level); None: off
    level: LevelOptions | None = field(default_factory=LevelOptions)
    # plausibility gates (height above the road, size in metres, distance from the drive
    # path, per class: hdmap.pipeline.gates); None turns them off
    gates: GateLimits | None = field(default_factory=GateLimits)
    # evidence images while perceiving (hdmap.pipeline.evidence); None: none kept
    evidence: EvidenceOptions | None = None


@dataclass(slots=True)
class SessionResult:
    session_id: str
    applied: bool
    adds: list[str]
    deletes: list[str]
    keeps: list[str]
    counts: dict[str, int]
    timings_s: dict[str, float]
    observations: list[Observation] = field(default_factory=list)
    # this session's check against the surveyed objects it faced (mapping.session_check;
    # None when none was made: another delete rule, or a session applied before)
    check: SessionCheck | None = None
    # every session's check in the area re-derived (the fleet's verdicts as they stand now)
    checks: dict[str, SessionCheck] = field(default_factory=dict)
    # the bundle's warnings, then the pipeline's (PerceivedSession.warnings)
    warnings: list[Problem] = field(default_factory=list)
    # where the session looked, with the map-aided correction (evidence of its misses)
    views: ViewTrack | None = None

    @property
    def quarantined(self) -> bool:
        return self.check is not None and self.check.quarantined


def select_keyframes(t_ns: NDArray[np.int64], position_enu: F64, usable: NDArray[np.bool_],
                     every_s: float, every_m: float) -> NDArray[np.int64]:
    """Indices of usable frames at least ``every_s`` after the previous keyframe and
    ``every_m`` metres (ENU) away from it; a stopped car yields no new keyframes."""
    out: list[int] = []
    last_t: int | None = None
    last_p: F64 | None = None
    for i in np.flatnonzero(usable):
        if last_t is not None and last_p is not None and (
                t_ns[i] - last_t < every_s * 1e9
                or np.linalg.norm(position_enu[i] - last_p) < every_m):
            continue
        out.append(int(i))
        last_t, last_p = int(t_ns[i]), position_enu[i]
    return np.array(out, dtype=np.int64)


ProgressFn = Callable[[str, float], None]  # (stage, fraction done 0-1)


@dataclass(slots=True)
class PerceivedSession:
    """What the perception stage hands the mapping stage (stored between them, so mapping
    can be redone alone): the keyframe poses, the usable detections (``det.frame`` indexes
    the keyframes), the session's observations before the map-aided correction, and the
    camera. Plain arrays; :mod:`hdmap.pipeline.codec` turns it into bytes and back."""

    session_id: str
    device_id: str
    key_t_ns: NDArray[np.int64]
    key_position_llh: F64
    key_ned_from_camera: F64
    det: Detections
    observations: list[Observation]
    K: F64 | None
    width: int
    height: int
    counts: dict[str, int]
    timings_s: dict[str, float]
    light: str = "day"  # day, dusk or night: session_light
    # what the job reports without failing: the bundle's warnings (read_session_warned),
    # then the pipeline's own (frames.none_accurate_enough, frames.no_keyframe)
    warnings: list[Problem] = field(default_factory=list)
    # the evidence images (PipelineOptions.evidence); not part of the stored bytes (codec):
    # the service stores them beside them
    evidence: EvidenceSet | None = None

    def key_poses(self) -> FramePoses:
        n = len(self.key_t_ns)
        return FramePoses(self.key_t_ns, self.key_position_llh, self.key_ned_from_camera,
                          np.ones(n, bool), np.full(n, "", "<U1"), 0.0)

    def trajectory(self, max_points: int = 2000) -> list[list[float]]:
        """[lon, lat, h, t_ns] of the keyframes, thinned to at most ``max_points``."""
        n = len(self.key_t_ns)
        idx: list[int] = np.unique(np.linspace(0, n - 1, min(n, max_points)).astype(int)
                                   ).tolist() if n else []
        return [[float(self.key_position_llh[i, 1]), float(self.key_position_llh[i, 0]),
                 float(self.key_position_llh[i, 2]), int(self.key_t_ns[i])] for i in idx]


def process_bundle(path: str | Path, perception: Perception, store: MapStore,
                   options: PipelineOptions | None = None) -> SessionResult:
    """Read and check ``path`` (raises :class:`BundleError`), then :func:`process_session`."""
    opts = options or PipelineOptions()
    clock = _Clock()
    session, warnings = read_session_warned(path, opts.read)
    clock.lap("read")
    result = map_perceived(perceive_session(session, perception, opts, warnings=warnings),
                           store, opts)
    result.timings_s = {**clock.laps, **result.timings_s}
    return result


def process_session(session: Session, perception: Perception, store: MapStore,
                    options: PipelineOptions | None = None) -> SessionResult:
    """Both stages in one process: :func:`perceive_session`, then :func:`map_perceived`."""
    opts = options or PipelineOptions()
    return map_perceived(perceive_session(session, perception, opts), store, opts)


def session_poses(session: Session, options: PipelineOptions | None = None) -> FramePoses:
    """Each frame's pose as the pipeline computes it (provider preference, gap limit and
    levelling from ``options``): what ``hdmap poses`` prints and what perception uses."""
    opts = options or PipelineOptions()
    return frame_poses(session, opts.read.gnss_provider_preference, opts.read.max_gnss_gap_s,
                       level=opts.level)


def perceive_session(session: Session, perception: Perception,
                     options: PipelineOptions | None = None,
                     progress: ProgressFn | None = None,
                     warnings: Sequence[Problem] = ()) -> PerceivedSession:
    """Stage 1 (GPU-capable, no map needed): poses, keyframes, detections with depth,
    located detections, per-session clusters. Raises :class:`BundleError` for a session that
    cannot be placed; ``warnings`` (the bundle's, from
    :func:`hdmap.bundle.validate.read_session_warned`) are carried on, with the pipeline's
    own added (:func:`keyframe_warnings`)."""
    opts = options or PipelineOptions()
    clock = _Clock()
    sid = session.session_id
    poses = session_poses(session, opts)
    if not poses.usable.any():
        raise BundleError(Problem("frames.none_usable", "no frame could be placed: every frame "
                                  "lies outside the GNSS or orientation tracks",
                                  file="frames.csv", hint="record GNSS and orientation for the "
                                  "whole time the camera runs"))
    origin = poses.position_llh[np.flatnonzero(poses.usable)[0]]
    cam_enu = enu_from_geodetic(np.nan_to_num(poses.position_llh), origin)
    h_acc = _frame_h_acc(session, poses, opts)
    usable = poses.usable & (h_acc <= opts.max_h_acc_m)
    inaccurate = int((poses.usable & ~usable).sum())
    keys = select_keyframes(poses.t_ns, cam_enu, usable, opts.keyframe_every_s,
                            opts.keyframe_every_m)
    found = [*warnings, *keyframe_warnings(inaccurate, len(keys), h_acc[poses.usable],
                                           session.gnss.file if session.gnss else None, opts)]
    clock.lap("poses")
    det = perception.detect(session, keys, poses=poses,
                            progress=None if progress is None else
                            (lambda done, total: progress("perceiving", done / max(total, 1))))
    clock.lap("perceive")
    sub = _stage_timings(det)  # decode / detect / depth, when the perception measures them
    if sub:
        clock.laps["perceive"] = round(max(0.0, clock.laps["perceive"] - sum(sub.values())), 4)
        clock.laps.update(sub)
    raw = det
    det = _usable_detections(det, opts)
    llh = _locate(session, poses, det)
    gate_counts: dict[str, int] = {}
    if opts.gates is not None and len(det):
        keep, dropped = gate_located(session, poses, keys, det, llh, opts.gates)
        det, llh = det.select(keep), llh[keep]
        gate_counts = {"gated": int((~keep).sum()),
                       **{f"gate:{k}": int(v) for k, v in sorted(dropped.items())}}
    clock.lap("locate")
    dev = session.manifest.get("device")
    device = str(dev.get("id", "")) if isinstance(dev, dict) else ""
    obs = cluster_session(det.cls, llh, det.confidence, det.frame, poses.t_ns[det.frame], sid,
                          device, opts.params, float(np.nanmedian(h_acc[keys])) if len(keys)
                          else 0.0, camera_llh=poses.position_llh[det.frame])
    clock.lap("cluster")
    evidence = None
    if opts.evidence is not None:
        evidence = collect_evidence(session, keys, raw, det, llh, obs, opts.params,
                                    opts.evidence)
        fit_budget(evidence, int(opts.evidence.max_share * bundle_bytes(session.path)))
        clock.lap("evidence")
    k = session.intrinsics
    pos = np.searchsorted(keys, det.frame)  # detections index the keyframes from here on
    key_det = Detections(pos.astype(np.int64), det.cls, det.confidence, det.box_xyxy,
                         det.depth_m, det.meta)
    return PerceivedSession(
        sid, device, poses.t_ns[keys], poses.position_llh[keys], poses.ned_from_camera[keys],
        key_det, obs, None if k is None else np.asarray(k.K, np.float64),
        0 if k is None else k.width, 0 if k is None else k.height,
        {"frames": len(poses.t_ns), "keyframes": len(keys), "inaccurate_frames": inaccurate,
         "detections": len(det), "observations": len(obs), "warnings": len(found),
         **gate_counts}, clock.laps,
        session_light(session.manifest, poses.position_llh[keys], poses.t_ns[keys]), found,
        evidence)


def keyframe_warnings(inaccurate: int, keyframes: int, h_acc_m: F64, gnss_file: str | None,
                      opts: PipelineOptions) -> list[Problem]:
    """A session that yields no keyframe is processed (nothing to map), but says why:
    ``frames.none_accurate_enough``. A keyframe is the first accurate frame and every one
    after it that moved far enough, so no keyframe means every placed frame's GNSS accuracy
    is worse than ``max_h_acc_m`` (``HDMAP_MAX_H_ACC_M``)."""
    if keyframes:
        return []
    best = float(np.min(h_acc_m)) if h_acc_m.size else float("nan")
    return [Problem(
        "frames.none_accurate_enough", f"all {inaccurate} placed frames were dropped: their "
        f"GNSS horizontal accuracy (best {best:.3g} m) is worse than the limit of "
        f"{opts.max_h_acc_m:g} m, so no keyframe was processed", file=gnss_file,
        severity="warning", hint="record with a better GNSS fix, or raise HDMAP_MAX_H_ACC_M "
        f"above {best:.3g} where positions this coarse are acceptable")]


def session_light(manifest: Mapping[str, object], position_llh: F64,
                  t_ns: NDArray[np.int64]) -> str:
    """The light a session was recorded in: what its manifest states
    (:func:`hdmap.mapping.existence.stated_light`), else the sun's elevation at the middle
    keyframe (:func:`hdmap.geo.sun.light_at`; daylight without keyframes)."""
    stated = stated_light(manifest)
    if stated is not None:
        return stated
    ok = np.flatnonzero(np.isfinite(position_llh).all(axis=1))
    if len(ok) == 0:
        return "day"
    mid = int(ok[len(ok) // 2])
    return light_at(float(position_llh[mid, 0]), float(position_llh[mid, 1]), int(t_ns[mid]))


def map_perceived(p: PerceivedSession, store: MapStore,
                  options: PipelineOptions | None = None,
                  dry_run: bool = False) -> SessionResult:
    """Stage 2 (database-bound): fetch the surveyed map around the drive, map-aided
    correction, where the session looked, and the atomic, idempotent apply."""
    opts = options or PipelineOptions()
    clock = _Clock()
    keys = np.arange(len(p.key_t_ns), dtype=np.int64)
    poses = p.key_poses()
    region = session_region(p, opts.region_margin_m)
    survey = store.survey_objects_in(region)
    clock.lap("fetch")
    obs = p.observations
    key_poses = poses
    if opts.align:
        obs, al = align_session(obs, survey, opts.align_params, p.key_t_ns)
        key_poses = corrected_poses(poses, keys, al)
    t_ns = int(p.key_t_ns[0]) if len(keys) else 0
    views = view_track(key_poses, keys, p.K, p.width, p.height, p.det, opts.max_range_m,
                       p.light)
    evidence = SessionEvidence(p.session_id, t_ns, tuple(obs), views=views)
    clock.lap("align")
    diff = store.apply(evidence, region, opts.params, dry_run=dry_run)
    clock.lap("apply")
    return SessionResult(
        p.session_id, diff.applied, [a.object_id for a in diff.adds], diff.deletes, diff.keeps,
        {**p.counts, "survey_objects": len(survey), "candidates": len(diff.candidates)},
        {**p.timings_s, **clock.laps}, list(obs), diff.checks.get(p.session_id), diff.checks,
        list(p.warnings), views)


def session_region(p: PerceivedSession, margin_m: float) -> Region:
    """The region a perceived session is mapped in: its keyframes' box grown by
    ``margin_m``."""
    origin = p.key_position_llh[0] if len(p.key_t_ns) else np.zeros(3)
    return _region(p.key_position_llh if len(p.key_t_ns) else origin[None], origin, margin_m)


def view_track(poses: FramePoses, keys: NDArray[np.int64], K: F64 | None, width: int,
               height: int, det: Detections, max_range_m: float,
               light: str = "day") -> ViewTrack | None:
    """Where the session looked (keyframe poses), what it detected (occluders: every
    detection but the flat ones, a marking or a manhole on the road hides nothing) and in
    which light; ``det.frame`` indexes ``keys``."""
    if K is None:
        return None
    det = det.select(~np.isin(det.cls, FLAT_CLASSES))
    order = np.argsort(det.frame, kind="stable")
    return ViewTrack(poses.position_llh[keys], poses.ned_from_camera[keys], K, width,
                     height, det.frame[order].astype(np.int64), det.box_xyxy[order],
                     det.depth_m[order], max_range_m, light)


def corrected_poses(poses: FramePoses, keys: NDArray[np.int64], al: Alignment) -> FramePoses:
    """Frame poses with the map-aided correction applied at the keyframes: position bias
    (east, north, up) and heading (about the vertical)."""
    if not len(keys):
        return poses
    pos = poses.position_llh.copy()
    R = poses.ned_from_camera.copy()
    pos[keys] = geodetic_from_enu(np.column_stack([al.bias_en_m, al.up_m]), pos[keys])
    R[keys] = rot_z(-al.heading_rad) @ R[keys]  # counter-clockwise from above = -about down
    return replace(poses, position_llh=pos, ned_from_camera=R)


def _stage_timings(det: Detections) -> dict[str, float]:
    t = det.meta.get("timings_s")
    return {str(k): float(v) for k, v in t.items()} if isinstance(t, dict) else {}


def _frame_h_acc(session: Session, poses: FramePoses, opts: PipelineOptions) -> F64:
    g = session.gnss
    if g is None or not len(g):
        return np.zeros(len(poses.t_ns))
    g = g.preferred(opts.read.gnss_provider_preference)
    acc = np.nan_to_num(g.h_acc_m, nan=0.0)
    order = np.argsort(g.t_ns, kind="stable")
    return np.interp(poses.t_ns, g.t_ns[order], acc[order])


def _usable_detections(det: Detections, opts: PipelineOptions) -> Detections:
    lo, hi = opts.depth_range_m
    ok = (det.confidence >= opts.min_confidence) & np.isfinite(det.depth_m) & (
        det.depth_m >= lo) & (det.depth_m <= min(hi, opts.max_range_m))
    return det.select(ok)


def _locate(session: Session, poses: FramePoses, det: Detections) -> F64:
    if not len(det):
        return np.empty((0, 3))
    k = session.intrinsics
    assert k is not None
    uv = undistort_pixels(det.centre_uv(), k.K, k.distortion_model, k.distortion)
    return locate(uv, det.depth_m, k.K, poses.ned_from_camera[det.frame],
                  poses.position_llh[det.frame])


def _region(positions_llh: F64, origin: F64, margin_m: float) -> Region:
    enu = enu_from_geodetic(positions_llh, origin)
    lo = geodetic_from_enu(np.array([enu[:, 0].min() - margin_m, enu[:, 1].min() - margin_m,
                                     0.0]), origin)
    hi = geodetic_from_enu(np.array([enu[:, 0].max() + margin_m, enu[:, 1].max() + margin_m,
                                     0.0]), origin)
    return Region(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


class _Clock:
    def __init__(self) -> None:
        self.t = time.perf_counter()
        self.laps: dict[str, float] = {}

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.laps[name] = round(self.laps.get(name, 0.0) + now - self.t, 4)
        self.t = now
