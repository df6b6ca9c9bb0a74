"""Write native bundle v1 directories (the example bundle, tests, and later the simulator)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray


def write_json(path: Path, doc: dict[str, Any]) -> None:
    path.write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n")


def write_csv(path: Path, columns: dict[str, Sequence[Any] | NDArray[Any]],
              formats: dict[str, str] | None = None) -> None:
    """Columns in the given order; floats as ``%.9g`` unless ``formats`` says otherwise."""
    formats = formats or {}
    names = list(columns)
    n = len(next(iter(columns.values()))) if columns else 0
    cols = []
    for name in names:
        v = columns[name]
        fmt = formats.get(name)
        if fmt is not None:
            cols.append([fmt % x for x in v])
        elif isinstance(v, np.ndarray) and v.dtype.kind == "f":
            cols.append(["" if not np.isfinite(x) else f"{x:.9g}" for x in v])
        else:
            cols.append([str(x) for x in v])
    lines = [",".join(names)] + [",".join(c[i] for c in cols) for i in range(n)]
    path.write_text("\n".join(lines) + "\n")


def write_frames(root: Path, t_ns: NDArray[np.int64], images: Sequence[NDArray[np.uint8]],
                 ext: str = ".png") -> None:
    """Write ``frames/NNNNNN<ext>`` and ``frames.csv`` (t_ns, file)."""
    (root / "frames").mkdir(parents=True, exist_ok=True)
    files = []
    for i, img in enumerate(images):
        name = f"frames/{i:06d}{ext}"
        ok, buf = cv2.imencode(ext, img)
        if not ok:
            raise ValueError(f"cannot encode frame {i}")
        (root / name).write_bytes(buf.tobytes())
        files.append(name)
    write_csv(root / "frames.csv", {"t_ns": t_ns.tolist(), "file": files})


class VideoSink:
    """Streams frames into ``video.mp4`` (MPEG-4 part 2) without holding them in memory."""

    def __init__(self, root: Path, width: int, height: int, fps: float) -> None:
        self.path = root / "video.mp4"
        self._vw = cv2.VideoWriter(str(self.path), cv2.VideoWriter.fourcc(*"mp4v"), fps,
                                   (width, height))
        if not self._vw.isOpened():
            raise OSError(f"cannot open a video writer for {self.path}")
        self.count = 0

    def write(self, bgr: NDArray[np.uint8]) -> None:
        self._vw.write(bgr)
        self.count += 1

    def close(self) -> None:
        self._vw.release()

    def __enter__(self) -> VideoSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_video(root: Path, t_ns: NDArray[np.int64], images: Sequence[NDArray[np.uint8]],
                fps: float) -> None:
    """Write ``video.mp4`` (MPEG-4 part 2) and ``frames.csv`` (t_ns, frame_index)."""
    h, w = images[0].shape[:2]
    with VideoSink(root, w, h, fps) as sink:
        for img in images:
            sink.write(img)
    write_frame_index(root, t_ns)


def write_frame_index(root: Path, t_ns: NDArray[np.int64]) -> None:
    """``frames.csv`` for a video: t_ns, frame_index."""
    write_csv(root / "frames.csv", {"t_ns": t_ns.tolist(), "frame_index": list(range(len(t_ns)))})
