"""Writing a simulation: bundles (native format v1) under ``bundles/``, ground truth under
``truth/``, and a training set (images, YOLO labels, depth maps) under ``train/``."""

from __future__ import annotations

import dataclasses
import datetime as dt
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from hdmap.bundle.writer import VideoSink, write_csv, write_frame_index, write_json
from hdmap.geo.rotations import quat_from_matrix
from hdmap.lab.sim.drive import geodetic
from hdmap.lab.sim.oracle import OracleNoise, OraclePerception
from hdmap.lab.sim.render import Renderer
from hdmap.lab.sim.session import SimOptions, SimSession, make_sessions
from hdmap.lab.sim.world import Landmark, World, WorldSpec, build_world
from hdmap.mapping.types import CLASSES

Progress = Callable[[str, int, int], None]
APP = "hdmap-sim 0.1"


@dataclasses.dataclass(frozen=True, slots=True)
class SimResult:
    out: Path
    world: World
    sessions: list[SimSession]

    def bundle(self, s: SimSession) -> Path:
        return self.out / "bundles" / s.session_id


def simulate(out: Path, opts: SimOptions, spec: WorldSpec | None = None,
             progress: Progress | None = None) -> SimResult:
    """Write a whole simulation into ``out`` (created). Same options, same bytes."""
    world = build_world(spec or WorldSpec(seed=opts.seed))
    sessions = make_sessions(world, opts)
    (out / "bundles").mkdir(parents=True, exist_ok=True)
    write_truth(out / "truth", world, sessions, opts)
    oracle = OraclePerception(world, {s.session_id: s.camera for s in sessions},
                              OracleNoise.none())
    for s in sessions:
        write_bundle(out / "bundles" / s.session_id, world, s, opts, oracle, out, progress)
    return SimResult(out, world, sessions)


def manifest(s: SimSession, opts: SimOptions) -> dict[str, Any]:
    start = dt.datetime.fromtimestamp(s.t0_ns // 1_000_000_000, tz=dt.UTC)
    return {
        "format": "hdmap-bundle", "format_version": 1, "session_id": s.session_id,
        "device": {"id": s.phone.device_id, "model": s.phone.model, "os": "simulated",
                   "app_version": f"{APP} ({'rendered' if opts.render else 'placeholder'} "
                                  "frames)"},
        "start_time_utc": start.strftime("%Y-%m-%dT%H:%M:%SZ"), "time_base": "unix_ns",
        "sensors": {"format": "native", "orientation": {"convention": "quat_ned_from_body",
                                                        "heading_reference": "magnetic"}},
        "camera": {"mount": s.phone.mount, "clock_offset_ns": 0, "height_m": s.phone.height_m},
        "conditions": {"light": s.look.condition, "weather": s.look.weather},
    }


def write_bundle(root: Path, world: World, s: SimSession, opts: SimOptions,
                 oracle: OraclePerception, out: Path, progress: Progress | None) -> None:
    root.mkdir(parents=True, exist_ok=True)
    write_json(root / "manifest.json", manifest(s, opts))
    p = s.phone
    write_json(root / "intrinsics.json", {
        "width": p.width, "height": p.height, "fx": p.fx, "fy": p.fx, "cx": p.cx, "cy": p.cy,
        "distortion": {"model": "none", "coefficients": []}})
    g = s.gnss
    write_csv(root / "gnss.csv", {k: (v.tolist() if k == "t_ns" else v) for k, v in g.items()},
              formats={"lat_deg": "%.9f", "lon_deg": "%.9f", "height_m": "%.3f"})
    q = quat_from_matrix(s.ned_from_body_reported)
    q = q * np.where(q[:, :1] < 0, -1.0, 1.0)
    write_csv(root / "orientation.csv", {"t_ns": s.attitude_t_ns.tolist(), "qw": q[:, 0],
                                         "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3]},
              formats={c: "%.9f" for c in ("qw", "qx", "qy", "qz")})
    for name, xyz in s.imu.items():
        write_csv(root / f"{name}.csv", {"t_ns": s.attitude_t_ns.tolist(), "x": xyz[:, 0],
                                         "y": xyz[:, 1], "z": xyz[:, 2]},
                  formats={c: "%.5f" for c in "xyz"})
    if s.obd_t_ns is not None and s.obd_speed is not None:
        write_csv(root / "obd.csv", {"t_ns": s.obd_t_ns.tolist(), "speed_mps": s.obd_speed})
    write_frames(root, world, s, opts, oracle, out, progress)


def write_frames(root: Path, world: World, s: SimSession, opts: SimOptions,
                 oracle: OraclePerception, out: Path, progress: Progress | None) -> None:
    """``video.mp4`` + ``frames.csv``; truth boxes per frame; every ``train_every``-th
    rendered frame into the training set."""
    cam = s.camera
    n = len(s.frames_t_ns)
    boxes: list[tuple[Any, ...]] = []
    renderer = Renderer(world, cam.K, cam.width, cam.height, s.look,
                        seed=opts.seed * 1000 + s.index) if opts.render else None
    blank = placeholder_frame(cam.width, cam.height) if renderer is None else None
    with VideoSink(root, cam.width, cam.height, opts.fps) as sink:
        for f in range(n):
            if renderer is None:
                assert blank is not None
                sink.write(blank)
                boxes += [(f, world.after[b.index].object_id, world.after[b.index].cls,
                           *np.round(b.box_xyxy, 2), round(b.visible, 3), round(b.depth_m, 3))
                          for b in oracle.truth_boxes(cam, f)]
            else:
                frame = renderer.render(cam.enu[f], cam.enu_from_camera[f])
                sink.write(frame.bgr)
                fb = rendered_boxes(world, frame.object_index, frame.area_px, frame.depth_m)
                boxes += [(f, *b) for b in fb]
                if opts.train_every and f % opts.train_every == 0:
                    export_training_frame(out / "train", f"{s.session_id[:8]}_{f:06d}",
                                          frame.bgr, frame.depth_m, fb, cam.width, cam.height)
            if progress and (f % 30 == 0 or f == n - 1):
                progress(s.session_id, f + 1, n)
    write_frame_index(root, s.frames_t_ns + s.clock_offset_ns)  # the phone's clock
    truth_dir = out / "truth" / "sessions"
    write_csv(truth_dir / f"{s.session_id}_boxes.csv", {
        "frame": [b[0] for b in boxes], "object_id": [b[1] for b in boxes],
        "class": [b[2] for b in boxes], "u0": [b[3] for b in boxes],
        "v0": [b[4] for b in boxes], "u1": [b[5] for b in boxes], "v1": [b[6] for b in boxes],
        "visible": [b[7] for b in boxes], "depth_m": [b[8] for b in boxes]})


def placeholder_frame(width: int, height: int) -> NDArray[np.uint8]:
    """What ``--no-render`` writes: grey road below, sky above the image centre row."""
    img = np.empty((height, width, 3), np.uint8)
    img[: height // 2] = (225, 200, 170)
    img[height // 2:] = (80, 80, 80)
    return img


def rendered_boxes(world: World, ids: NDArray[np.int32], area: NDArray[np.int32],
                   depth: NDArray[np.float32], min_px: int = 12) -> list[tuple[Any, ...]]:
    """Visible landmarks of one rendered frame: (object_id, class, u0, v0, u1, v1, visible
    fraction, depth at the box centre) from the id buffer (boxes of visible pixels)."""
    out: list[tuple[Any, ...]] = []
    found = np.unique(ids[ids >= 0])
    for i in found:
        vs, us = np.nonzero(ids == i)
        if len(us) < min_px:
            continue
        u0, v0, u1, v1 = int(us.min()), int(vs.min()), int(us.max()), int(vs.max())
        d = float(depth[(v0 + v1) // 2, (u0 + u1) // 2])
        lm = world.after[int(i)]
        out.append((lm.object_id, lm.cls, u0, v0, u1, v1,
                    round(len(us) / max(int(area[i]), 1), 3),
                    round(d, 3) if np.isfinite(d) else ""))
    return out


def export_training_frame(root: Path, name: str, bgr: NDArray[np.uint8],
                          depth: NDArray[np.float32], boxes: list[tuple[Any, ...]],
                          width: int, height: int) -> None:
    """``images/NAME.jpg``, ``labels/NAME.txt`` (YOLO: class cx cy w h, normalised) and
    ``depth/NAME.png`` (uint16, metres x 256, 0 = no depth, as KITTI)."""
    for d in ("images", "labels", "depth"):
        (root / d).mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(root / "images" / f"{name}.jpg"), bgr, [cv2.IMWRITE_JPEG_QUALITY, 92])
    lines = []
    for _, cls, u0, v0, u1, v1, vis, _ in boxes:
        if vis < 0.3:
            continue
        cx, cy = (u0 + u1 + 1) / 2 / width, (v0 + v1 + 1) / 2 / height
        lines.append(f"{CLASSES.index(cls)} {cx:.6f} {cy:.6f} {(u1 - u0 + 1) / width:.6f} "
                     f"{(v1 - v0 + 1) / height:.6f}")
    (root / "labels" / f"{name}.txt").write_text("".join(x + "\n" for x in lines))
    d16 = np.where(np.isfinite(depth) & (depth < 255.0), depth * 256.0, 0.0)
    cv2.imwrite(str(root / "depth" / f"{name}.png"), np.round(d16).astype(np.uint16))
    names = "".join(f"  {i}: {c}\n" for i, c in enumerate(CLASSES))
    (root / "data.yaml").write_text(f"path: .\ntrain: images\nval: images\nnames:\n{names}")


def write_truth(root: Path, world: World, sessions: list[SimSession], opts: SimOptions) -> None:
    """``hdmap_before.geojson`` (the map to import), ``world_after.geojson``,
    ``changes.json``, ``world.json`` (spec to rebuild the world) and per-session camera truth."""
    (root / "sessions").mkdir(parents=True, exist_ok=True)
    write_json(root / "hdmap_before.geojson", geojson(world, world.before))
    write_json(root / "world_after.geojson", geojson(world, world.after))
    before = {lm.object_id for lm in world.before}
    write_json(root / "changes.json", {
        "added": world.added, "removed": world.removed,
        "unchanged": sorted(before - set(world.removed)),
        "counts": {"before": len(world.before), "added": len(world.added),
                   "removed": len(world.removed),
                   "dynamic": sum(lm.cls == "dynamic_obstacle" for lm in world.after)}})
    write_json(root / "world.json", {"spec": dataclasses.asdict(world.spec),
                                     "origin_llh": list(world.origin_llh),
                                     "options": {k: v for k, v in dataclasses.asdict(opts).items()
                                                 if not isinstance(v, dict)}})
    for s in sessions:
        c = s.camera
        R = c.enu_from_camera.reshape(-1, 9)
        cols: dict[str, Any] = {"t_ns": c.t_ns.tolist(), "e_m": c.enu[:, 0], "n_m": c.enu[:, 1],
                                "u_m": c.enu[:, 2]}
        cols |= {f"r{i}{j}": R[:, 3 * i + j] for i in range(3) for j in range(3)}
        write_csv(root / "sessions" / f"{s.session_id}_camera.csv", cols,
                  formats={k: "%.6f" for k in cols if k != "t_ns"})
        write_json(root / "sessions" / f"{s.session_id}.json", {
            "session_id": s.session_id, "index": s.index, "phone": dataclasses.asdict(s.phone),
            "look": dataclasses.asdict(s.look), "speed_mps": s.route.speed_mps,
            "declination_deg": s.declination_deg,
            "K": s.camera.K.tolist(), "width": c.width, "height": c.height,
            "clock_offset_ns": s.clock_offset_ns})


def geojson(world: World, items: list[Landmark]) -> dict[str, Any]:
    """Points at each landmark's box centre: lon, lat, ellipsoidal height (WGS84)."""
    enu = np.array([lm.box.centre for lm in items], dtype=np.float64).reshape(-1, 3)
    llh = geodetic(world, enu) if len(items) else np.empty((0, 3))
    feats = [{"type": "Feature", "id": lm.object_id,
              "geometry": {"type": "Point", "coordinates": [round(float(p[1]), 9),
                                                            round(float(p[0]), 9),
                                                            round(float(p[2]), 3)]},
              "properties": {"id": lm.object_id, "class": lm.cls,
                             "size_m": [round(2 * x, 3) for x in lm.box.half]}}
             for lm, p in zip(items, llh, strict=True)]
    return {"type": "FeatureCollection", "features": feats}

