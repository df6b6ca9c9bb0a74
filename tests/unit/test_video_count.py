"""A video's frame count from its MP4 index equals the count by decoding every frame; a file
whose index points past its end (cut short) is counted by decoding, which finds fewer."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from hdmap.bundle.images import _decoded_frame_count, _indexed_frame_count


def _video(path: Path, n: int) -> Path:
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (64, 48))
    for k in range(n):
        w.write(np.full((48, 64, 3), k * 7 % 255, np.uint8))
    w.release()
    return path


def test_index_count_is_the_decoded_count(tmp_path: Path) -> None:
    p = _video(tmp_path / "v.mp4", 37)
    assert _indexed_frame_count(p) == _decoded_frame_count(p) == 37


def test_a_cut_file_is_counted_by_decoding(tmp_path: Path) -> None:
    p = _video(tmp_path / "v.mp4", 40)
    data = p.read_bytes()
    moov = data.find(b"moov") - 4
    assert moov > 0
    # 3000 bytes of frame data gone, the index kept: its last samples now lie past the end
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[:moov - 6000] + data[moov - 3000:])
    assert _indexed_frame_count(cut) is None
    assert _decoded_frame_count(cut) < 40
    # the index itself cut off: no moov, counted by decoding
    cut.write_bytes(data[:moov])
    assert _indexed_frame_count(cut) is None
    # not an MP4 container: no index to read
    avi = tmp_path / "v.avi"
    avi.write_bytes(b"RIFF")
    assert _indexed_frame_count(avi) is None
