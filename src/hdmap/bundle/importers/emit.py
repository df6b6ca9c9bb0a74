"""Write a :class:`Recording` as a native bundle v1, all or nothing.

The bundle is written into a hidden sibling folder of ``out``, validated with
:func:`hdmap.bundle.validate.validate`, and only then renamed to ``out``: an import that
fails leaves nothing behind (the partial folder is removed). Frame images and videos are
hard-linked where the file system allows it, else copied.
"""

from __future__ import annotations

import os
import shutil
import uuid
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from hdmap import __version__
from hdmap.bundle.importers.recording import ImageFrames, Recording, VideoFrames
from hdmap.bundle.importers.track import level_quaternions
from hdmap.bundle.open import ReadOptions
from hdmap.bundle.validate import Report, validate
from hdmap.bundle.writer import write_csv, write_json
from hdmap.errors import BundleError, Problem

IDENTITY = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]


def link_or_copy(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def manifest(rec: Recording) -> dict[str, Any]:
    t0 = int(min(rec.track.t_ns.min(), rec.frames.t_ns.min()))
    start = datetime.fromtimestamp(t0 // 10**9, tz=UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    return {
        "format": "hdmap-bundle", "format_version": 1, "session_id": str(uuid.uuid4()),
        "device": {"id": f"import-{rec.source}", "model": rec.device_model[:200], "os": "",
                   "app_version": f"hdmap-import {__version__}"},
        "start_time_utc": start, "time_base": "unix_ns",
        "sensors": {"format": "native", "orientation": {
            "convention": "quat_ned_from_body", "heading_reference": rec.heading_reference}},
        "camera": {"mount": "matrix", "body_from_camera": IDENTITY,
                   "clock_offset_ns": int(rec.clock_offset_ns)},
        "import": {"source": rec.source, "files": [s[-300:] for s in rec.sources[:1000]],
                   "assumed": [{"code": a.code, "detail": a.detail[:300]}
                               for a in rec.assumed]},
    }


def intrinsics_doc(rec: Recording) -> dict[str, Any]:
    k = rec.intrinsics
    return {"width": k.width, "height": k.height, "fx": k.fx, "fy": k.fy, "cx": k.cx,
            "cy": k.cy, "distortion": {"model": k.distortion_model,
                                       "coefficients": list(k.distortion)}}


def write_bundle(rec: Recording, root: Path) -> None:
    """Write every part of ``rec`` into the (new, empty) folder ``root``."""
    write_json(root / "manifest.json", manifest(rec))
    write_json(root / "intrinsics.json", intrinsics_doc(rec))
    tr = rec.track
    n = len(tr)
    write_csv(root / "gnss.csv", {
        "t_ns": tr.t_ns.tolist(), "lat_deg": tr.lat_deg, "lon_deg": tr.lon_deg,
        "height_m": tr.height_m, "h_acc_m": tr.h_acc_m, "v_acc_m": np.full(n, np.nan),
        "speed_mps": tr.speed_mps, "bearing_deg": tr.bearing_deg, "provider": [tr.provider] * n,
    }, formats={"lat_deg": "%.10f", "lon_deg": "%.10f", "height_m": "%.3f"})
    q = level_quaternions(rec.heading_deg)
    write_csv(root / "orientation.csv", {
        "t_ns": rec.attitude_t_ns.tolist(), "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2],
        "qz": q[:, 3]}, formats={c: "%.12f" for c in ("qw", "qx", "qy", "qz")})
    for name, t, xyz in (("accel", rec.accel_t_ns, rec.accel_mps2),
                         ("gyro", rec.gyro_t_ns, rec.gyro_radps)):
        if t is not None and xyz is not None and len(t):
            write_csv(root / f"{name}.csv", {"t_ns": t.tolist(), "x": xyz[:, 0],
                                             "y": xyz[:, 1], "z": xyz[:, 2]})
    frames = rec.frames
    if isinstance(frames, ImageFrames):
        (root / "frames").mkdir()
        names = []
        for i, src in enumerate(frames.files):
            name = f"frames/{i:06d}{src.suffix.lower()}"
            link_or_copy(src, root / name)
            names.append(name)
        write_csv(root / "frames.csv", {"t_ns": frames.t_ns.tolist(), "file": names})
    elif isinstance(frames, VideoFrames):
        link_or_copy(frames.video, root / "video.mp4")
        write_csv(root / "frames.csv", {"t_ns": (frames.t_ns - rec.clock_offset_ns).tolist(),
                                        "frame_index": list(range(len(frames.t_ns)))
                                        if frames.frame_index is None
                                        else frames.frame_index.tolist()})


def emit(rec: Recording, out: Path, options: ReadOptions | None = None) -> Report:
    """Write ``rec`` to ``out`` (which must not exist) and validate it. Raises
    :class:`BundleError` (``import.out_exists``, or the validation errors) and leaves nothing
    behind when it fails; returns the validation report (its warnings) when it succeeds."""
    if out.exists():
        raise BundleError(Problem("import.out_exists", "the output folder already exists",
                                  file=str(out), hint="give a new --out path, or remove it"))
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.partial-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        write_bundle(rec, tmp)
        report, _ = validate(tmp, options)
        errors = [p for p in report.problems if p.severity == "error"]
        if errors:
            raise BundleError(errors)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    report.path = str(out)
    return report
