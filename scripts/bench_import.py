"""Benchmark: read the telemetry of a 10-minute 1080p GoPro (or, ``--source camm``, CAMM;
``blackvue``: BlackVue's ``free/gps `` NMEA log; ``gpx`` / ``nmea``: a video with a separate
track file) MP4 (what ``hdmap import`` reads before it writes the bundle), on a synthetic file
whose ``mdat`` is a sparse hole. The NMEA logs and the GPX track are 10 Hz (RMC + GGA).

The movie: an HEVC-labelled 1920x1080 video track of 18,000 samples (30 FPS, 10 minutes,
~222 kB each: 4 GB of ``mdat`` never written nor read), and a GPMF track of 600 one-second
payloads (GPS5 10 Hz, ACCL 200 Hz, GYRO 400 Hz) -- or a CAMM track of 126,000 one-packet
samples (accel and gyro 100 Hz, type 6 GPS 10 Hz) -- at the end of the ``mdat``; ``co64``.
Measured: :func:`detect` (finds the track), the telemetry read into a :class:`Recording`
(``read_recording``) and the bytes of the file read. Not measured: writing and validating the
bundle, whose frame count decodes the video (docs/benchmarks.md says what that costs).
Usage: python scripts/bench_import.py [--minutes 10] [--source gopro|camm|blackvue|gpx|nmea]
[--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests.mp4_build

from tests.mp4_build import (
    TrackSpec,
    blackvue_free,
    camm_drive,
    camm_track,
    drive_north,
    gga,
    gopro_second,
    gpx,
    rmc,
    sample_entry,
    sparse_movie,
    visual_entry,
)

from hdmap.bundle.importers import ImportOptions, detect, read_recording

T0 = datetime(2026, 5, 28, 9, 30, 0, tzinfo=UTC)
FRAME_BYTES = 222_222  # 4 GB over 10 minutes at 30 FPS: a GoPro's 60 Mbit/s


def _indexed_frame_count(path: Path) -> int | None:
    from hdmap.bundle.images import _indexed_frame_count as count

    return count(path)


def make(path: Path, minutes: float, source: str) -> int:
    seconds = round(minutes * 60)
    n = seconds * 30
    video = TrackSpec("vide", visual_entry("hvc1", 1920, 1080), 30_000, [1001] * n,
                      [FRAME_BYTES] * n)
    points = drive_north(T0, seconds, hz=10.0)
    if source in ("blackvue", "gpx", "nmea"):
        lines = [line for t, lat, lon in points for line in (rmc(t, lat, lon), gga(t, lat, lon))]
        extra = b""
        if source == "blackvue":
            extra = blackvue_free([f"[{int(t.timestamp() * 1000)}]{line}"
                                   for (t, _, _), pair in zip(points, zip(
                                       lines[::2], lines[1::2], strict=True), strict=True)
                                   for line in pair])
        elif source == "gpx":
            path.with_suffix(".gpx").write_text(gpx(points))
        else:
            path.with_suffix(".nmea").write_text("\r\n".join(lines))
        sparse_movie(path, n * FRAME_BYTES + 1024, [(video, None)], extra=extra,
                     creation_unix_s=int(T0.timestamp()))
        return n * FRAME_BYTES + 1024
    if source == "camm":
        meta, payloads = camm_track(camm_drive(T0.timestamp(), seconds))
    else:
        payloads = [gopro_second(T0, s) for s in range(seconds)]
        meta = TrackSpec("meta", sample_entry("gpmd"), 1000, [1000] * seconds, [])
    size = n * FRAME_BYTES + sum(len(p) for p in payloads) + 1024
    sparse_movie(path, size, [(video, None), (meta, payloads)])
    return size


def bytes_read() -> int:
    """This process's bytes read so far (Linux /proc/self/io ``rchar``), -1 elsewhere."""
    try:
        for line in Path("/proc/self/io").read_text().splitlines():
            if line.startswith("rchar:"):
                return int(line.split()[1])
    except OSError:
        return -1
    return -1


def grab_rate(tmp: Path, frames: int) -> float:
    """Frames per second of OpenCV's ``grab()`` (what validation's frame count does) on a
    1080p MPEG-4 part 2 video of ``frames`` noise frames."""
    import cv2
    import numpy as np

    path = tmp / "decode.mp4"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"mp4v"), 30.0, (1920, 1080))
    rng = np.random.default_rng(0)
    base = rng.integers(0, 255, (1080, 1920, 3), dtype=np.uint8)
    for i in range(frames):
        w.write(np.roll(base, i * 8, axis=1))
    w.release()
    cap = cv2.VideoCapture(str(path))
    started, n = time.perf_counter(), 0
    while cap.grab():
        n += 1
    cap.release()
    return n / (time.perf_counter() - started)


def flow_fps(tmp: Path, frames: int) -> tuple[float, int]:
    """Video frames per second that ``--refine-offset``'s optical flow gets through
    (:func:`flow_rate`: every frame grabbed, 5 pairs a second decoded and compared) on a 1080p
    MPEG-4 part 2 clip of ``frames`` sliding noise frames at 30 FPS; and the pairs it made."""
    import cv2
    import numpy as np

    from hdmap.bundle.importers.flow_offset import flow_rate
    from hdmap.bundle.importers.mp4 import open_movie

    path = tmp / "flow.mp4"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"mp4v"), 30.0, (1920, 1080))
    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur(rng.integers(0, 255, (1080, 1920, 3), dtype=np.uint8), (0, 0), 3)
    for i in range(frames):
        w.write(np.roll(base, i * 8, axis=1))
    w.release()
    video = open_movie(path).video()
    assert video is not None
    started = time.perf_counter()
    t, _ = flow_rate(path, video.start_ns())
    return frames / (time.perf_counter() - started), len(t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--source", choices=["gopro", "camm", "blackvue", "gpx", "nmea"],
                    default="gopro")
    ap.add_argument("--decode-frames", type=int, default=0,
                    help="also time validation's frame count on a 1080p clip of N frames")
    ap.add_argument("--flow-frames", type=int, default=0,
                    help="also time --refine-offset's optical flow on a 1080p clip of N frames")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "GX010001.MP4"
        size = make(path, args.minutes, args.source)
        read_before = bytes_read()
        started = time.perf_counter()
        kind = detect([path])
        detect_s = time.perf_counter() - started
        started = time.perf_counter()
        rec = read_recording(kind, [path], ImportOptions(fov_deg=None if kind == "gopro"
                                                         else 118.0))
        read_s = time.perf_counter() - started
        read_bytes = bytes_read() - read_before
        on_disk = path.stat().st_blocks * 512
        started = time.perf_counter()  # validation's frame count, from the MP4 index
        indexed = _indexed_frame_count(path)
        index_count_s = time.perf_counter() - started
        fps = grab_rate(Path(tmp), args.decode_frames) if args.decode_frames else None
        flow = flow_fps(Path(tmp), args.flow_frames) if args.flow_frames else None
    out = {"input": args.source, "source": kind, "minutes": args.minutes, "file_bytes": size,
           "bytes_on_disk": on_disk,
           "bytes_read": read_bytes, "detect_s": round(detect_s, 3),
           "telemetry_read_s": round(read_s, 3),
           "frame_count_from_index": indexed, "frame_count_from_index_s": round(index_count_s, 3),
           "frames": len(rec.frames.t_ns), "gnss_fixes": len(rec.track),
           "accel_rows": 0 if rec.accel_t_ns is None else len(rec.accel_t_ns),
           "gyro_rows": 0 if rec.gyro_t_ns is None else len(rec.gyro_t_ns)}
    if fps is not None:
        out["validate_grab_fps_1080p"] = round(fps, 1)
        out["validate_frame_count_s_estimate"] = round(len(rec.frames.t_ns) / fps, 1)
    if flow is not None:
        out["refine_flow_fps_1080p"] = round(flow[0], 1)
        out["refine_flow_pairs"] = flow[1]
        out["refine_10_minutes_s_estimate"] = round(18_000 / flow[0], 1)
    if args.json:
        print(json.dumps(out))
        return
    for k, v in out.items():
        print(f"{k:>18}: {v}")


if __name__ == "__main__":
    main()
