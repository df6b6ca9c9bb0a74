"""The frame rules of ``hdmap validate`` (:mod:`hdmap.bundle.validate`): frames inside the
GNSS span (``frames.outside_gnss_span``), image files present and decodable at the size the
intrinsics say (a sample of them), a video readable, of that size and holding every frame
``frames.csv`` names (``frames.video_*``, ``frames.wrong_size``)."""

from __future__ import annotations

import numpy as np

from hdmap.bundle.fs import Limits
from hdmap.bundle.images import decode_frame, video_frame_count, video_size
from hdmap.bundle.model import Frames, Intrinsics, Session
from hdmap.bundle.open import ReadOptions
from hdmap.bundle.textcheck import quoted
from hdmap.errors import BundleError, Problem

IMAGE_SAMPLE = 50  # frames decoded per bundle (first, last and evenly spaced between)
OUTSIDE_SPAN_ERROR_FRACTION = 0.5


def frame_problems(session: Session, options: ReadOptions) -> list[Problem]:
    frames = session.frames
    assert frames is not None
    out: list[Problem] = []
    gnss = session.gnss.preferred(options.gnss_provider_preference) if session.gnss else None
    if gnss is not None and len(gnss) >= 2 and len(frames):
        lo, hi = gnss.t_ns.min(), gnss.t_ns.max()
        outside = (frames.t_ns < lo) | (frames.t_ns > hi)
        if outside.any():
            frac = outside.mean()
            out.append(Problem(
                "frames.outside_gnss_span", f"{int(outside.sum())} of {len(frames)} frames lie "
                "outside the GNSS time span; they cannot be placed", file=frames.file,
                row=int(frames.line[np.flatnonzero(outside)[0]]),
                severity="error" if frac > OUTSIDE_SPAN_ERROR_FRACTION else "warning",
                hint="start GNSS before the camera, or check the camera clock offset"))
    if options.check_images:
        out += _images(session, frames)
    return out


def _images(session: Session, frames: Frames) -> list[Problem]:
    out: list[Problem] = []
    k = session.intrinsics
    if frames.video is not None:
        try:
            return _video(frames, k)
        except BundleError as exc:
            return exc.problems
    assert frames.files is not None and frames.fs is not None
    for i, name in enumerate(frames.files):
        if not frames.fs.exists(name):
            out.append(Problem("bundle.missing_file", f"frame file {quoted(name)} is missing",
                               file=frames.file, row=int(frames.line[i]),
                               hint="add the file or drop its row"))
    n = len(frames.files)
    sample = sorted(set(np.linspace(0, n - 1, min(n, IMAGE_SAMPLE)).astype(int).tolist()))
    for i in sample:
        name = frames.files[i]
        if not frames.fs.exists(name):
            continue
        try:
            img = decode_frame(frames, i)
        except BundleError as exc:
            out += exc.problems
            continue
        if k is not None and (img.shape[1], img.shape[0]) != (k.width, k.height):
            out.append(_wrong_size(name, (img.shape[1], img.shape[0]), k.width, k.height))
    return out


def _video(frames: Frames, k: Intrinsics | None) -> list[Problem]:
    assert frames.fs is not None and frames.video is not None
    out: list[Problem] = []
    if frames.fs.size(frames.video) == 0:
        return [Problem("bundle.empty_file", "video file is empty (0 bytes)", file=frames.video,
                        hint="write the video, or list image files in frames.csv")]
    size = video_size(frames)
    if size is None:
        return [Problem("frames.video_unreadable", "video cannot be opened",
                        file=frames.video, hint="encode the video as H.264 or MPEG-4")]
    max_pixels = getattr(frames.fs, "limits", Limits()).max_image_pixels
    if size[0] * size[1] > max_pixels or min(size) <= 0:
        return [Problem("frames.image_too_large", f"video frames are {size[0]}x{size[1]} "
                        f"pixels (limit {max_pixels} pixels)", file=frames.video,
                        hint="record at the camera's video resolution")]
    if k is not None and size != (k.width, k.height):
        out.append(_wrong_size(frames.video, size, k.width, k.height))
    count = video_frame_count(frames)
    if count < 0:
        return [Problem("frames.video_unreadable", "video cannot be opened",
                        file=frames.video, hint="encode the video as H.264 or MPEG-4")]
    assert frames.frame_index is not None
    if len(frames) and int(frames.frame_index.max()) >= count:
        out.append(Problem("frames.video_frame_missing", f"frames.csv names frame "
                           f"{int(frames.frame_index.max())} but the video has {count}",
                           file=frames.file, hint="list only frames the video holds"))
    return out


def _wrong_size(file: str, size: tuple[int, int], w: int, h: int) -> Problem:
    return Problem("frames.wrong_size", f"image is {size[0]}x{size[1]}, intrinsics say {w}x{h}",
                   file=file, hint="intrinsics must describe the stored frames (after scaling)")
