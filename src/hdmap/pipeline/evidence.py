"""Evidence images: what an analyst looks at to trust a change (issue 28).

Images are made only from keyframes on which every detector of the perception ran
(:func:`fully_detected`: the real-image COCO detector, the one that finds real people and
vehicles, runs on every ``HDMAP_REAL_DETECTOR_EVERY``-th keyframe only). Of those, about
every ``view_every``-th keyframe is downscaled ("views", so that the mapping stage can show
where a missed object should have been: :func:`miss_image`; :func:`choose_views`), and for
each located observation one JPEG crop of its best detection on such a keyframe (the box
with a margin, long side at most ``crop_px``) and a keyframe: a view, with the detection's
box in its pixels. Every ``dynamic_obstacle`` box (persons, vehicles) a detector found in a
frame is pixelated in every image made from it (:func:`blur_boxes`) before anything is
encoded; no face or plate model is used (none is in the package registries this project
draws on), so the whole box of a person or vehicle is what is blurred. A person or vehicle
no detector finds in that frame is not blurred.

Plain arrays and bytes here; where they are stored is the service's business
(``hdmap.service.evidence``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from hdmap.bundle.images import iter_frames
from hdmap.bundle.model import Session
from hdmap.geo.geodesy import enu_from_geodetic, ned_from_geodetic
from hdmap.geo.visibility import Occluders
from hdmap.mapping.types import Observation, Params
from hdmap.ports import FULLY_DETECTED, Detections

F64 = NDArray[np.float64]
U8 = NDArray[np.uint8]
DYNAMIC = "dynamic_obstacle"


@dataclass(frozen=True, slots=True)
class EvidenceOptions:
    crop_px: int = 256  # a crop's long side at most (px)
    crop_margin: float = 0.25  # the box grows by this share of its size on each side
    keyframe_px: int = 256  # a keyframe's (and a view's) long side (px)
    view_every: int = 5  # keep every n-th keyframe as a view (misses are drawn on them)
    jpeg_quality: int = 60
    dynamic_min_confidence: float = 0.2  # dynamic boxes at least this sure are blurred
    max_misses: int = 200  # per session, the missed objects drawn (nearest passes first)
    max_share: float = 0.05  # all images at most this share of the bundle's bytes; 0: no cap


@dataclass(slots=True)
class EvidenceSet:
    """One session's evidence: ``images`` (name -> JPEG bytes; names like ``crop-3``),
    ``observations`` (one entry per observation: its id, class, llh, time, range,
    confidence and the names of its crop and keyframe) and ``views`` (per view: name,
    keyframe position, time, size and the scale from the full frame)."""

    session_id: str
    images: dict[str, bytes] = field(default_factory=dict)
    observations: list[dict[str, Any]] = field(default_factory=list)
    views: list[dict[str, Any]] = field(default_factory=list)
    sizes: dict[str, tuple[int, int]] = field(default_factory=dict)  # name -> (w, h)
    budget: dict[str, Any] = field(default_factory=dict)  # hdmap.pipeline.evidence_budget


def blur_boxes(img: U8, boxes_xyxy: F64, block_px: int = 0) -> U8:
    """``img`` with each box pixelated (blocks of ``block_px``, or an eighth of the box's
    short side, at least 6 px) and then box-blurred: a face or a plate inside is unreadable.
    Pixels outside every box are untouched. A copy; boxes are clipped to the image."""
    out = img.copy()
    h, w = img.shape[:2]
    for u0, v0, u1, v1 in np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4):
        x0, y0 = max(0, int(np.floor(u0))), max(0, int(np.floor(v0)))
        x1, y1 = min(w, int(np.ceil(u1))), min(h, int(np.ceil(v1)))
        if x1 - x0 < 2 or y1 - y0 < 2:
            continue
        roi = out[y0:y1, x0:x1]
        block = block_px or max(6, min(x1 - x0, y1 - y0) // 8)
        small = cv2.resize(roi, (max(1, (x1 - x0) // block), max(1, (y1 - y0) // block)),
                           interpolation=cv2.INTER_AREA)
        big = cv2.resize(small, (x1 - x0, y1 - y0), interpolation=cv2.INTER_NEAREST)
        k = max(3, block | 1)
        out[y0:y1, x0:x1] = cv2.blur(big, (k, k))
    return out


def encode_jpeg(img: U8, quality: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return bytes(buf.tobytes())


def downscale(img: U8, long_px: int) -> tuple[U8, float]:
    """``img`` with its long side at most ``long_px`` and the scale applied (<= 1)."""
    h, w = img.shape[:2]
    s = min(1.0, long_px / max(h, w))
    if s >= 1.0:
        return img, 1.0
    size = (max(1, round(w * s)), max(1, round(h * s)))
    return np.asarray(cv2.resize(img, size, interpolation=cv2.INTER_AREA), np.uint8), float(s)


def crop(img: U8, box_xyxy: F64, margin: float, long_px: int) -> U8:
    """The box grown by ``margin`` of its size on each side, clipped to the image, with its
    long side at most ``long_px``."""
    h, w = img.shape[:2]
    u0, v0, u1, v1 = (float(x) for x in box_xyxy)
    mu, mv = margin * max(u1 - u0, 4.0), margin * max(v1 - v0, 4.0)
    x0, y0 = max(0, int(u0 - mu)), max(0, int(v0 - mv))
    x1, y1 = min(w, int(np.ceil(u1 + mu))), min(h, int(np.ceil(v1 + mv)))
    if x1 <= x0 or y1 <= y0:
        x0, y0, x1, y1 = 0, 0, w, h
    return downscale(img[y0:y1, x0:x1], long_px)[0]


def members(obs: list[Observation], det: Detections, llh: F64,
            params: Params) -> list[NDArray[np.int64]]:
    """Per observation, the detections (indices into ``det``) it was clustered from, as far
    as a position tells: of the same class, located within twice the class's clustering
    distance of the observation."""
    out: list[NDArray[np.int64]] = []
    for o in obs:
        idx = np.flatnonzero(det.cls == o.cls) if len(det) else np.empty(0, np.int64)
        if len(idx):
            en = enu_from_geodetic(llh[idx], np.asarray(o.llh, dtype=np.float64))[:, :2]
            idx = idx[np.hypot(en[:, 0], en[:, 1]) <= 2.0 * params.eps_m.get(o.cls, 1.5)]
        out.append(idx.astype(np.int64))
    return out


def best_detections(obs: list[Observation], det: Detections, llh: F64,
                    params: Params) -> list[int | None]:
    """Per observation, the detection (index into ``det``) it is best seen in: of its
    :func:`members`, the one with the largest box (the nearest good view); ``None`` when
    none is that close."""
    area = _areas(det)
    return [int(m[np.argmax(area[m])]) if len(m) else None
            for m in members(obs, det, llh, params)]


def _areas(det: Detections) -> F64:
    b = det.box_xyxy
    return np.asarray((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]), dtype=np.float64)


def collect_evidence(session: Session, keys: NDArray[np.int64], raw: Detections,
                     det: Detections, llh: F64, obs: list[Observation], params: Params,
                     opts: EvidenceOptions) -> EvidenceSet:
    """The evidence images of one session. ``keys``: the keyframes (frame indices);
    ``raw``: every detection the perception returned (its dynamic boxes are blurred);
    ``det``/``llh``: the usable, located detections the observations ``obs`` were clustered
    from (``frame`` indexes the session's frames in both). An observation's crop is of its
    best detection; its keyframe is a view (shared with the misses and with other
    observations): the view among its detections' frames with the largest box, or, when
    none of them is a view, its best detection's frame made one; ``box`` is the detection's
    box in that view's pixels."""
    ev = EvidenceSet(session.session_id)
    if session.frames is None or not len(keys):
        return ev
    key_pos = {int(f): p for p, f in enumerate(keys)}
    full = fully_detected(keys, raw)
    views = choose_views(keys, full, opts.view_every)
    area = _areas(det)
    crops: dict[int, list[int]] = {}  # frame -> observations cropped from it
    shown: list[tuple[int, int] | None] = []  # per observation: (its crop, its keyframe)
    for j, m in enumerate(members(obs, det, llh, params)):
        m = m[np.isin(det.frame[m], list(full))]  # only frames every detector ran on
        if not len(m):
            shown.append(None)
            continue
        best = int(m[np.argmax(area[m])])
        on_view = m[np.isin(det.frame[m], list(views))]
        key = int(on_view[np.argmax(area[on_view])]) if len(on_view) else best
        views.setdefault(int(det.frame[key]), key_pos[int(det.frame[key])])
        crops.setdefault(int(det.frame[best]), []).append(j)
        shown.append((best, key))
    dyn = (raw.cls == DYNAMIC) & (raw.confidence >= opts.dynamic_min_confidence)
    wanted = sorted(set(crops) | set(views))
    scale: dict[int, float] = {}
    for frame, img in zip(wanted, iter_frames(session.frames, wanted), strict=True):
        img = blur_boxes(img, raw.box_xyxy[dyn & (raw.frame == frame)])
        for j in crops.get(frame, []):
            pair = shown[j]
            assert pair is not None
            _put(ev, f"crop-{j}", crop(img, det.box_xyxy[pair[0]], opts.crop_margin,
                                        opts.crop_px), opts)
        if frame in views:
            small, scale[frame] = downscale(img, opts.keyframe_px)
            name = f"view-{views[frame]}"
            _put(ev, name, small, opts)
            ev.views.append({"name": name, "key": views[frame], "frame": frame,
                             "t_ns": int(session.frames.t_ns[frame]), "scale": scale[frame]})
    for j, pair in enumerate(shown):
        if pair is not None:
            ev.observations.append(_observation_doc(obs[j], det, pair, j, views, scale))
    ev.views.sort(key=lambda v: int(v["key"]))
    return ev


def fully_detected(keys: NDArray[np.int64], raw: Detections) -> set[int]:
    """The keyframes (frame indices) every detector of the perception ran on: those its
    ``meta[FULLY_DETECTED]`` lists, or every keyframe when the perception lists none (one
    detector, on every frame)."""
    listed = raw.meta.get(FULLY_DETECTED)
    every = {int(f) for f in keys}
    if not isinstance(listed, (list, tuple, np.ndarray)):
        return every
    return every & {int(f) for f in listed}


def choose_views(keys: NDArray[np.int64], full: set[int], view_every: int) -> dict[int, int]:
    """The views (frame -> keyframe position): of the keyframes in ``full``, the first and
    then each at least ``view_every`` keyframes after the previous view."""
    views: dict[int, int] = {}
    last = -max(1, view_every)
    for p, f in enumerate(int(x) for x in keys):
        if f in full and p - last >= max(1, view_every):
            views[f] = p
            last = p
    return views


def _observation_doc(o: Observation, det: Detections, pair: tuple[int, int], j: int,
                     views: dict[int, int], scale: dict[int, float]) -> dict[str, Any]:
    best, key = pair
    frame = int(det.frame[key])
    s = scale[frame]
    u0, v0, u1, v1 = (float(x) * s for x in det.box_xyxy[key])
    return {"obs_id": o.obs_id, "cls": o.cls, "llh": list(o.llh), "t_ns": int(o.t_ns),
            "frame": int(det.frame[best]), "range_m": float(det.depth_m[best]),
            "confidence": float(det.confidence[best]), "crop": f"crop-{j}",
            "keyframe": f"view-{views[frame]}", "keyframe_range_m": float(det.depth_m[key]),
            "keyframe_confidence": float(det.confidence[key]),
            "box": [int(u0), int(v0), int(np.ceil(u1)), int(np.ceil(v1))]}


def _put(ev: EvidenceSet, name: str, img: U8, opts: EvidenceOptions) -> None:
    ev.images[name] = encode_jpeg(img, opts.jpeg_quality)
    ev.sizes[name] = (int(img.shape[1]), int(img.shape[0]))


@dataclass(frozen=True, slots=True)
class MissView:
    """Where a missed object falls in one view: pixel ``u``, ``v`` in the full frame,
    camera-frame depth ``z_m``, horizontal ``range_m``, and why the pass counted."""

    u: float
    v: float
    z_m: float
    range_m: float
    in_range: bool
    in_view: bool
    occluded: bool


def project_miss(obj_llh: tuple[float, float, float], cls: str, camera_llh: F64,
                 ned_from_camera: F64, K: F64, width: int, height: int, reach_m: float,
                 occluders: Occluders | None, frame: int) -> MissView:
    """The object seen from one camera pose: where it projects and whether it was within
    ``reach_m``, in the image and not hidden by a nearer detection of that frame (what
    :func:`hdmap.geo.visibility.in_view` decides for a pass)."""
    p = ned_from_geodetic(np.asarray(obj_llh, dtype=np.float64)[None], camera_llh)[0]
    pc = p @ ned_from_camera  # camera_from_ned = R.T
    z = float(pc[2])
    horiz = float(np.hypot(p[0], p[1]))
    zs = z if z > 1e-3 else 1e-3
    u = float(K[0, 0] * pc[0] / zs + K[0, 2])
    v = float(K[1, 1] * pc[1] / zs + K[1, 2])
    in_range = horiz <= reach_m and 0.2 <= z <= reach_m
    in_img = z > 0.2 and 0 <= u <= width and 0 <= v <= height
    hidden = bool(occluders is not None and in_img and occluders.hides(
        np.array([frame], dtype=np.int64), np.array([u]), np.array([v]),
        np.array([z]))[0])
    return MissView(u, v, z, horiz, in_range, in_img, hidden)


def miss_image(view_jpeg: bytes, scale: float, where: MissView, cls: str,
               quality: int) -> tuple[bytes, int, int]:
    """A stored view with the missed object's projected position drawn (a ring, a cross and
    its class and range), clamped to the border when it falls outside. JPEG, width, height."""
    decoded = cv2.imdecode(np.frombuffer(view_jpeg, np.uint8), cv2.IMREAD_COLOR)
    if decoded is None:
        raise ValueError("stored view is not a JPEG")
    img = np.asarray(decoded, np.uint8)
    h, w = img.shape[:2]
    u = int(np.clip(where.u * scale, 0, w - 1))
    v = int(np.clip(where.v * scale, 0, h - 1))
    r = max(6, int(min(w, h) * 0.05))
    colour = (0, 0, 255)
    cv2.circle(img, (u, v), r, colour, 2)
    cv2.drawMarker(img, (u, v), colour, cv2.MARKER_CROSS, r, 1)
    label = f"{cls} {where.range_m:.0f} m"
    ty = v - r - 4 if v - r - 4 > 10 else v + r + 12
    tx = int(np.clip(u - 4 * len(label) // 2, 0, max(0, w - 7 * len(label))))
    cv2.putText(img, label, (tx, ty), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 3,
                cv2.LINE_AA)
    cv2.putText(img, label, (tx, ty), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1,
                cv2.LINE_AA)
    return encode_jpeg(img, quality), w, h
