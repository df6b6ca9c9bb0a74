"""The clock offset between a video and its track, refined from the track's speed against the
video's optical flow (``hdmap import --refine-offset``).

How fast the image moves follows how fast the camera moves: the median optical-flow magnitude
(Farneback, on frames scaled to :data:`WIDTH_PX`) between consecutive frames, sampled at
:data:`SAMPLE_HZ`, rises and falls with the track's ground speed. The shift (within
+-:data:`MAX_SHIFT_S`, in steps of the sampling period) that best correlates the two
(Pearson r over the samples the track covers) corrects the start taken from the creation time.
It needs a drive whose speed changes (stops, turns, accelerations): a constant speed, or a
peak below :data:`MIN_R`, leaves the start as it was (and says so). The video is decoded
(:data:`SAMPLE_HZ` pairs of frames a second), which is why it is asked for, not done always.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from hdmap.bundle.importers.track import WGS84
from hdmap.bundle.model import F64, I64

SAMPLE_HZ = 5.0
WIDTH_PX = 160
MAX_SHIFT_S = 10.0
MIN_R = 0.6
MIN_SAMPLES = 10


@dataclass(frozen=True, slots=True)
class FlowOffset:
    shift_ns: int | None  # None: no clear peak (``why``)
    r: float
    samples: int
    why: str = ""


def flow_rate(video: Path, frame_media_ns: I64) -> tuple[I64, F64]:
    """(media ns, median flow px/s) for pairs of consecutive frames, :data:`SAMPLE_HZ` a
    second (frame times from the MP4's index, ``frame_media_ns``)."""
    n = len(frame_media_ns)
    if n < 2:
        return np.empty(0, np.int64), np.empty(0)
    fps = (n - 1) / max((int(frame_media_ns[-1]) - int(frame_media_ns[0])) / 1e9, 1e-9)
    step = max(1, round(fps / SAMPLE_HZ))
    wanted = set(range(0, n - 1, step))
    cap = cv2.VideoCapture(str(video))
    times: list[int] = []
    rates: list[float] = []
    prev: np.ndarray | None = None
    try:
        for i in range(n):
            if not cap.grab():
                break
            if i not in wanted and i - 1 not in wanted:
                prev = None
                continue
            ok, frame = cap.retrieve()
            if not ok:
                break
            h, w = frame.shape[:2]
            gray = cv2.cvtColor(cv2.resize(frame, (WIDTH_PX, max(1, round(h * WIDTH_PX / w)))),
                                cv2.COLOR_BGR2GRAY)
            if prev is not None and i - 1 in wanted:
                flow = cv2.calcOpticalFlowFarneback(prev, gray, None, 0.5, 3, 15, 3, 5, 1.2, 0)
                dt_s = (int(frame_media_ns[i]) - int(frame_media_ns[i - 1])) / 1e9
                if dt_s > 0:
                    times.append((int(frame_media_ns[i]) + int(frame_media_ns[i - 1])) // 2)
                    rates.append(float(np.median(np.hypot(flow[..., 0], flow[..., 1]))) / dt_s)
            prev = gray
    finally:
        cap.release()
    return np.array(times, np.int64), np.array(rates, np.float64)


def track_speed(utc_ns: I64, lat_deg: F64, lon_deg: F64) -> tuple[I64, F64]:
    """Ground speed (m/s) between consecutive fixes, at their midpoints."""
    if len(utc_ns) < 2:
        return np.empty(0, np.int64), np.empty(0)
    _, _, dist = WGS84.inv(lon_deg[:-1], lat_deg[:-1], lon_deg[1:], lat_deg[1:])
    dt = np.diff(utc_ns) / 1e9
    ok = dt > 0
    mid = (utc_ns[:-1] + np.diff(utc_ns) // 2)[ok]
    return mid.astype(np.int64), np.asarray(dist, np.float64)[ok] / dt[ok]


def estimate_shift(flow_media_ns: I64, flow_px_s: F64, start_utc_ns: int, speed_utc_ns: I64,
                   speed_mps: F64) -> FlowOffset:
    """The shift (ns) to add to ``start_utc_ns`` that best correlates flow and speed."""
    if len(flow_px_s) < MIN_SAMPLES or len(speed_mps) < 2:
        return FlowOffset(None, float("nan"), len(flow_px_s), "too few samples")
    if float(np.std(speed_mps)) < 0.2 or float(np.std(flow_px_s)) <= 0:
        return FlowOffset(None, float("nan"), len(flow_px_s), "the speed does not change")
    step_ns = round(1e9 / SAMPLE_HZ)
    shifts = np.arange(-round(MAX_SHIFT_S * SAMPLE_HZ), round(MAX_SHIFT_S * SAMPLE_HZ) + 1)
    best: tuple[float, int, int] = (-2.0, 0, 0)
    for k in shifts:
        t = flow_media_ns + start_utc_ns + int(k) * step_ns
        inside = (t >= speed_utc_ns[0]) & (t <= speed_utc_ns[-1])
        if int(inside.sum()) < MIN_SAMPLES:
            continue
        v = np.interp(t[inside].astype(np.float64), speed_utc_ns.astype(np.float64), speed_mps)
        f = flow_px_s[inside]
        if np.std(v) <= 0 or np.std(f) <= 0:
            continue
        r = float(np.corrcoef(f, v)[0, 1])
        if r > best[0]:
            best = (r, int(k) * step_ns, int(inside.sum()))
    r, shift, count = best
    if r < MIN_R:
        return FlowOffset(None, r, count, f"the best correlation is r = {r:.2f} < {MIN_R}")
    return FlowOffset(shift, r, count)
