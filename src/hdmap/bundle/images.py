"""Camera frames: the frame table (``frames.csv``), Sensor Logger's ``Camera/`` folder, and
decoding frames from image files or a video with OpenCV."""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from hdmap.bundle.csvtable import read_table
from hdmap.bundle.fs import BundleFS
from hdmap.bundle.model import Frames
from hdmap.errors import BundleError, Problem

FRAMES_FILE = "frames.csv"
VIDEO_FILE = "video.mp4"
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
_CAMERA = re.compile(r"^(?P<prefix>.*)Camera/(?P<ms>\d{10,16})\.(?:jpe?g|png)$", re.I)


def read_frames(fs: BundleFS, manifest: dict[str, Any], sensor_prefix: str | None) -> Frames:
    """The frame table of a bundle: ``frames.csv`` (files or video frame indices) or, for a
    Sensor Logger source without one, the ``Camera/<epoch-ms>.jpg`` files."""
    offset = int(manifest.get("camera", {}).get("clock_offset_ns", 0))
    if fs.exists(FRAMES_FILE):
        data = fs.read_bytes(FRAMES_FILE)
        header = data.split(b"\n", 1)[0].decode("utf-8", errors="replace")
        if "frame_index" in header.split(","):
            t = read_table(data, FRAMES_FILE, ("frame_index",))
            if not fs.exists(VIDEO_FILE):
                raise BundleError(Problem(
                    "bundle.missing_file", f"{FRAMES_FILE} lists frame indices but there is no "
                    f"{VIDEO_FILE}", file=VIDEO_FILE, hint="add the video or list image files"))
            frames = Frames(name="frames", file=FRAMES_FILE, t_ns=t.t_ns + offset, line=t.line,
                            skipped=t.skipped, video=VIDEO_FILE,
                            frame_index=t.columns["frame_index"].astype(np.int64), fs=fs)
        else:
            t = read_table(data, FRAMES_FILE, (), (), ("file",))
            frames = Frames(name="frames", file=FRAMES_FILE, t_ns=t.t_ns + offset, line=t.line,
                            skipped=t.skipped, files=[str(f) for f in t.text["file"]], fs=fs)
        if t.problems:
            raise BundleError(t.problems)
        return frames
    if sensor_prefix is not None:
        found = sorted((int(m["ms"]), n) for n in fs.names() if (m := _CAMERA.match(n))
                       and m["prefix"] == sensor_prefix)
        if found:
            t_ns = np.array([ms for ms, _ in found], dtype=np.int64) * 1_000_000 + offset
            return Frames(name="frames", file=sensor_prefix + "Camera/", t_ns=t_ns,
                          line=np.arange(1, len(found) + 1, dtype=np.int64),
                          files=[n for _, n in found], fs=fs)
    raise BundleError(Problem(
        "bundle.missing_file", f"no {FRAMES_FILE} (and no Camera/<epoch-ms>.jpg frames)",
        file=FRAMES_FILE, hint="list every frame with its t_ns in frames.csv"))


def decode_frame(frames: Frames, i: int) -> NDArray[np.uint8]:
    """Frame ``i`` as BGR uint8; raises :class:`BundleError` ``frames.unreadable_image``."""
    if frames.fs is None:
        raise ValueError("frames are not attached to a bundle")
    if frames.files is not None:
        name = frames.files[i]
        if not frames.fs.exists(name):
            raise BundleError(Problem("bundle.missing_file", f"frame file {name!r} is missing",
                                      file=name, hint="add the file or drop its frames.csv row"))
        buf = np.frombuffer(frames.fs.read_bytes(name), dtype=np.uint8)
        img = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
        if img is None:
            raise BundleError(Problem("frames.unreadable_image", "image cannot be decoded",
                                      file=name, row=int(frames.line[i]),
                                      hint="store frames as JPEG or PNG"))
        return np.asarray(img, dtype=np.uint8)
    assert frames.video is not None and frames.frame_index is not None
    return video_frames(frames, [i])[0]


def video_frames(frames: Frames, which: list[int]) -> list[NDArray[np.uint8]]:
    """Decode the frames at table positions ``which`` (ascending) from the bundle's video."""
    return list(iter_frames(frames, which))


def iter_frames(frames: Frames, which: list[int]) -> Iterator[NDArray[np.uint8]]:
    """The frames at table positions ``which`` (ascending), one at a time (images or video;
    a video is decoded in one pass, never held whole)."""
    if frames.video is None:
        for i in which:
            yield decode_frame(frames, i)
        return
    assert frames.fs is not None and frames.frame_index is not None
    cap = cv2.VideoCapture(str(frames.fs.local_path(frames.video)))
    if not cap.isOpened():
        raise BundleError(Problem("frames.video_unreadable", "video cannot be opened",
                                  file=frames.video, hint="encode the video as H.264 or MPEG-4"))
    try:
        pos = 0
        for i in which:
            target = int(frames.frame_index[i])
            if target < pos:
                cap.set(cv2.CAP_PROP_POS_FRAMES, target)
                pos = target
            ok, img = False, None
            while pos <= target:
                ok, img = cap.read()
                pos += 1
                if not ok:
                    break
            if not ok or img is None:
                raise BundleError(Problem(
                    "frames.video_frame_missing", f"video has no frame {target}",
                    file=frames.video, row=int(frames.line[i]),
                    hint="frames.csv must list only frames the video holds"))
            yield np.asarray(img, dtype=np.uint8)
    finally:
        cap.release()


def video_frame_count(frames: Frames) -> int:
    assert frames.fs is not None and frames.video is not None
    cap = cv2.VideoCapture(str(frames.fs.local_path(frames.video)))
    try:
        if not cap.isOpened():
            return -1
        n = 0
        while cap.grab():
            n += 1
        return n
    finally:
        cap.release()


def video_size(frames: Frames) -> tuple[int, int] | None:
    assert frames.fs is not None and frames.video is not None
    cap = cv2.VideoCapture(str(frames.fs.local_path(frames.video)))
    try:
        if not cap.isOpened():
            return None
        return int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    finally:
        cap.release()
