"""Camera frames: the frame table (``frames.csv``), Sensor Logger's ``Camera/`` folder, and
decoding frames from image files or a video with OpenCV.

An image is judged from its bytes before it is decoded: only PNG and JPEG are decoded, their
width and height are read from the header (PNG ``IHDR``, JPEG ``SOFn``) and a frame over
``Limits.max_image_pixels`` is ``frames.image_too_large`` (a 30 KB PNG can claim 24000 x 24000,
1.7 GB decoded); a JPEG without its end marker or a PNG without ``IEND`` is truncated
(``frames.unreadable_image``). A JPEG's entropy-coded data is checked too: libjpeg-turbo
(simplejpeg, ``strict``) decodes it to grey and every error it would only warn about -- a bad
Huffman code, a segment that ends early, an unknown marker inside the scan -- refuses the
frame (OpenCV's decoder prints such a warning to stderr and returns the garbage). Damage that
still decodes to valid codes (a bit flip into another valid code) is beyond any decoder's
sight. Frame indices must be integers 0 <= i < 10^8.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import simplejpeg
from numpy.typing import NDArray

from hdmap.bundle.csvtable import read_table
from hdmap.bundle.fs import BundleFS, Limits
from hdmap.bundle.model import Frames
from hdmap.bundle.textcheck import quoted
from hdmap.errors import BundleError, Problem

FRAMES_FILE = "frames.csv"
VIDEO_FILE = "video.mp4"
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
MAX_FRAME_INDEX = 100_000_000
MAX_IMAGE_BYTES = 64 * 1024**2
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
JPEG_MAGIC = b"\xff\xd8\xff"
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
#: Sensor Logger frames: ``Camera/<Unix epoch ms>.jpg``, 13 digits (2001-09-09 .. 2286)
_CAMERA = re.compile(r"^(?P<prefix>.*)Camera/(?P<ms>[0-9]{13})\.(?:jpe?g|png)$", re.I)
#: Sensor Logger's camera video (awesome-sensor-logger VIDEO.md): ``<Unix epoch ms>.mp4``,
#: the name the time of the first frame; in ``Camera/`` or beside the CSVs
_CAMERA_VIDEO = re.compile(r"^(?P<prefix>.*?)(?:Camera/)?(?P<ms>[0-9]{13})\.(?:mp4|mov)$",
                           re.I)


def read_frames(fs: BundleFS, manifest: dict[str, Any], sensor_prefix: str | None) -> Frames:
    """The frame table of a bundle: ``frames.csv`` (files or video frame indices) or, for a
    Sensor Logger source without one, the ``Camera/<epoch-ms>.jpg`` files."""
    offset = int(manifest.get("camera", {}).get("clock_offset_ns", 0))
    if fs.exists(FRAMES_FILE):
        data = fs.read_text(FRAMES_FILE)
        header = data.split(b"\n", 1)[0].decode("utf-8", errors="replace")
        if "frame_index" in [c.strip() for c in header.split(",")]:
            t = read_table(data, FRAMES_FILE, ("frame_index",), text_checked=True)
            if not fs.exists(VIDEO_FILE):
                raise BundleError(Problem(
                    "bundle.missing_file", f"{FRAMES_FILE} lists frame indices but there is no "
                    f"{VIDEO_FILE}", file=VIDEO_FILE, hint="add the video or list image files"))
            index = t.columns["frame_index"]
            bad = ~((index >= 0) & (index < MAX_FRAME_INDEX) & (index == np.floor(index)))
            for i in np.flatnonzero(bad)[:20]:
                t.problems.append(Problem(
                    "frames.bad_frame_index", f"frame_index {index[i]:g} is not a whole number "
                    f"from 0 to {MAX_FRAME_INDEX - 1}", file=FRAMES_FILE, row=int(t.line[i]),
                    hint="frame_index counts the video's frames from 0"))
            frames = Frames(name="frames", file=FRAMES_FILE, t_ns=t.t_ns[~bad] + offset,
                            line=t.line[~bad], skipped=t.skipped + int(bad.sum()),
                            video=VIDEO_FILE,
                            frame_index=index[~bad].astype(np.int64), fs=fs)
        else:
            t = read_table(data, FRAMES_FILE, (), (), ("file",), text_checked=True)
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
        video = sensorlogger_video(fs, sensor_prefix, offset)
        if video is not None:
            return video
    raise BundleError(Problem(
        "bundle.missing_file", f"no {FRAMES_FILE} (and no Camera/<epoch-ms>.jpg frames or "
        "<epoch-ms>.mp4 video)",
        file=FRAMES_FILE, hint="list every frame with its t_ns in frames.csv"))


def sensorlogger_video(fs: BundleFS, sensor_prefix: str, offset_ns: int) -> Frames | None:
    """A Sensor Logger export's camera video, ``<epoch-ms>.mp4`` (VIDEO.md: the name is the
    Unix time of the first frame in ms; frame k at name + its sample time - the first
    sample's), every frame in the table; None when there is none. The sample times are
    the video track's decode times (``stts``), the presentation times of a video without
    B-frames. ``frames.video_unreadable`` for several videos or one that is no MP4 / MOV."""
    found = sorted((int(m["ms"]), n) for n in fs.names() if (m := _CAMERA_VIDEO.match(n))
                   and m["prefix"] == sensor_prefix)
    if not found:
        return None
    ms, name = found[0]
    if len(found) > 1:
        raise BundleError(Problem(
            "frames.video_unreadable", f"{len(found)} Sensor Logger videos "
            f"({', '.join(quoted(n) for _, n in found[:3])}); a bundle has one camera video",
            file=name, hint="export each recording on its own"))
    from hdmap.bundle.importers.mp4 import open_movie

    try:
        track = open_movie(Path(fs.local_path(name))).video()
    except BundleError as exc:
        raise BundleError(Problem("frames.video_unreadable", f"the video cannot be read "
                                  f"({exc.problems[0].message})", file=name,
                                  hint="export the recording again")) from exc
    if track is None or not len(track):
        raise BundleError(Problem("frames.video_unreadable", "the file has no video frames",
                                  file=name, hint="export the recording again"))
    start = track.start_ns()
    n = len(start)
    return Frames(name="frames", file=name, t_ns=ms * 1_000_000 + (start - start[0]) + offset_ns,
                  line=np.arange(1, n + 1, dtype=np.int64), video=name,
                  frame_index=np.arange(n, dtype=np.int64), fs=fs)


def decode_frame(frames: Frames, i: int) -> NDArray[np.uint8]:
    """Frame ``i`` as BGR uint8; raises :class:`BundleError` ``frames.unreadable_image``."""
    if frames.fs is None:
        raise ValueError("frames are not attached to a bundle")
    if frames.files is not None:
        name = frames.files[i]
        if not frames.fs.exists(name):
            raise BundleError(Problem("bundle.missing_file", f"frame file {name!r} is missing",
                                      file=name, hint="add the file or drop its frames.csv row"))
        row = int(frames.line[i])
        limits = getattr(frames.fs, "limits", Limits())
        if frames.fs.size(name) > MAX_IMAGE_BYTES:
            raise BundleError(Problem(
                "frames.image_too_large", f"image file is {frames.fs.size(name)} bytes, over "
                f"the limit of {MAX_IMAGE_BYTES}", file=name, row=row,
                hint="store frames as JPEG or PNG at the camera's video resolution"))
        data = frames.fs.read_bytes(name)
        check_image_bytes(data, name, row, limits.max_image_pixels)
        if data.startswith(JPEG_MAGIC):
            check_jpeg_data(data, name, row)
        try:
            img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
        except cv2.error as exc:
            raise _unreadable(name, row, f"the decoder failed ({quoted(exc, 80)})") from exc
        if img is None:
            raise _unreadable(name, row, "image cannot be decoded")
        return np.asarray(img, dtype=np.uint8)
    assert frames.video is not None and frames.frame_index is not None
    return video_frames(frames, [i])[0]


def _unreadable(name: str, row: int | None, why: str) -> BundleError:
    return BundleError(Problem("frames.unreadable_image", why, file=name, row=row,
                               hint="store frames as JPEG or PNG, written completely"))


def image_header_size(data: bytes) -> tuple[int, int] | None:
    """``(width, height)`` from a PNG's ``IHDR`` or a JPEG's ``SOFn`` header; None if absent."""
    if data.startswith(PNG_MAGIC):
        if len(data) < 24 or data[12:16] != b"IHDR":
            return None
        w, h = struct.unpack(">II", data[16:24])
        return int(w), int(h)
    if not data.startswith(JPEG_MAGIC):
        return None
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):
            i += 2
            continue
        if marker in (0xD9, 0xDA):  # end of image, or scan data before any frame header
            return None
        (length,) = struct.unpack(">H", data[i + 2:i + 4])
        if marker in _JPEG_SOF:
            if i + 9 > len(data):
                return None
            h, w = struct.unpack(">HH", data[i + 5:i + 9])
            return int(w), int(h)
        i += 2 + length
    return None


def check_image_bytes(data: bytes, name: str, row: int | None, max_pixels: int) -> None:
    """Raise unless ``data`` is a complete PNG or JPEG of at most ``max_pixels`` pixels --
    judged from its header, before anything is decoded."""
    if not data:
        raise BundleError(Problem("bundle.empty_file", "image file is empty (0 bytes)",
                                  file=name, row=row, hint="write the frame, or drop its row"))
    size = image_header_size(data)
    if size is None:
        raise _unreadable(name, row, "not a JPEG or PNG image (or its header is damaged)")
    w, h = size
    if w == 0 or h == 0 or w * h > max_pixels:
        raise BundleError(Problem(
            "frames.image_too_large" if w and h else "frames.unreadable_image",
            f"image header says {w}x{h} pixels (limit {max_pixels} pixels)", file=name, row=row,
            hint="store frames at the camera's video resolution"))
    if data.startswith(PNG_MAGIC):
        if b"IEND" not in data[-64:]:
            raise _unreadable(name, row, "PNG is truncated (no IEND chunk at its end)")
    elif data.rfind(b"\xff\xd9") < max(data.rfind(b"\xff\xda"), 2):
        raise _unreadable(name, row, "JPEG is truncated (no end-of-image marker after its "
                                     "scan data)")


def check_jpeg_data(data: bytes, name: str, row: int | None) -> None:
    """Raise ``frames.unreadable_image`` where libjpeg-turbo finds the JPEG's entropy-coded
    data damaged. The scan is decoded to grey (CMYK as it is): the whole Huffman stream is read,
    the colour conversion skipped -- about 24 ms for a 3264 x 2448 photo, where OpenCV's decode
    takes 37 to 63 ms."""
    try:
        space = simplejpeg.decode_jpeg_header(data)[2]
        simplejpeg.decode_jpeg(data, colorspace="CMYK" if space in ("CMYK", "YCCK") else "GRAY",
                               strict=True)
    except ValueError as exc:
        raise _unreadable(name, row, f"JPEG data is damaged: the decoder reports "
                                     f"{quoted(exc, 80)} (the frame would decode to garbage)"
                          ) from exc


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
            ok, img = True, None
            while pos < target and ok:  # frames before the target: demuxed and decoded,
                ok = cap.grab()  # never converted to BGR (retrieve) -- the same pixels
                pos += 1
            if ok:
                ok, img = cap.read()
                pos += 1
            if not ok or img is None:
                raise BundleError(Problem(
                    "frames.video_frame_missing", f"video has no frame {target}",
                    file=frames.video, row=int(frames.line[i]),
                    hint="frames.csv must list only frames the video holds"))
            yield np.asarray(img, dtype=np.uint8)
    finally:
        cap.release()


def video_frame_count(frames: Frames) -> int:
    """The video's frame count: from the MP4 / MOV sample index when it has one whose every
    sample lies inside the file (milliseconds for a 10-minute clip), else by demuxing every
    frame (a damaged or non-MP4 file; 126 s for 10 minutes of 1080p here)."""
    assert frames.fs is not None and frames.video is not None
    path = Path(frames.fs.local_path(frames.video))
    indexed = _indexed_frame_count(path)
    return indexed if indexed is not None else _decoded_frame_count(path)


def _indexed_frame_count(path: Path) -> int | None:
    from hdmap.bundle.importers.mp4 import open_movie

    if path.suffix.lower() not in (".mp4", ".mov", ".m4v"):
        return None
    try:
        track = open_movie(path).video()
    except BundleError:  # no moov, a damaged index: count by decoding, which says more
        return None
    if track is None or not len(track):
        return None
    ends = track.offsets + track.sizes
    return len(track) if int(ends.max()) <= path.stat().st_size else None


def _decoded_frame_count(path: Path) -> int:
    cap = cv2.VideoCapture(str(path))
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
