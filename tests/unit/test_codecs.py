"""What the stores and the two-stage pipeline keep between processes comes back as it went in,
the session's light included (views stored before it existed read as daylight)."""

from __future__ import annotations

import io

import numpy as np

from hdmap.mapping.types import ViewTrack
from hdmap.pipeline.codec import decode_perceived, encode_perceived
from hdmap.pipeline.run import PerceivedSession
from hdmap.ports import Detections
from hdmap.store.codec import VIEW_ARRAYS, decode_views, encode_views


def views(light: str) -> ViewTrack:
    rng = np.random.default_rng(0)
    return ViewTrack(rng.normal(size=(4, 3)), rng.normal(size=(4, 3, 3)), np.eye(3), 640, 480,
                     np.array([0, 2], np.int64), rng.normal(size=(2, 4)), np.array([3.0, 9.0]),
                     35.0, light)


def test_views_round_trip_with_their_light() -> None:
    v = views("night")
    back = decode_views(encode_views(v))
    assert back is not None and back.light == "night" and back.max_range_m == 35.0
    for name in ("position_llh", "ned_from_camera", "K", "occ_frame", "occ_box_xyxy",
                 "occ_depth_m"):
        assert np.array_equal(getattr(back, name), getattr(v, name))


def _npz(v: ViewTrack, light: bool) -> bytes:
    """A view track as rows before schema 5 kept it (an npz; the oldest without a light)."""
    buf = io.BytesIO()
    extra = {"light": np.str_(v.light)} if light else {}
    np.savez(buf, width=np.int64(v.width), height=np.int64(v.height),
             max_range_m=np.float64(v.max_range_m), **extra,
             **{k: getattr(v, k) for k in VIEW_ARRAYS})
    return buf.getvalue()


def test_views_stored_without_a_light_read_as_daylight() -> None:
    back = decode_views(_npz(views("dusk"), light=False))
    assert back is not None and back.light == "day"


def test_views_round_trip_raw_and_npz_rows_still_read() -> None:
    v = views("night")
    raw = encode_views(v)
    assert raw is not None and raw.startswith(b"HDV1")
    for blob in (raw, _npz(v, light=True)):
        back = decode_views(blob)
        assert back is not None
        assert (back.width, back.height, back.max_range_m, back.light) == (
            v.width, v.height, v.max_range_m, "night")
        for k in VIEW_ARRAYS:
            a, b = getattr(v, k), getattr(back, k)
            assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b), k


def test_perceived_session_round_trips_its_light() -> None:
    det = Detections(np.array([0], np.int64), np.array(["post"]), np.array([0.8]),
                     np.array([[1.0, 2.0, 3.0, 4.0]]), np.array([7.5]), {})
    p = PerceivedSession("s1", "d1", np.array([1, 2], np.int64), np.zeros((2, 3)),
                         np.stack([np.eye(3)] * 2), det, [], np.eye(3), 640, 480,
                         {"frames": 2}, {"perceive": 0.1}, "dusk")
    back = decode_perceived(encode_perceived(p))
    assert back.light == "dusk" and back.session_id == "s1" and back.counts == {"frames": 2}


def test_perceived_session_round_trips_its_warnings() -> None:
    """The bundle's warnings travel from perception to mapping in the stored output."""
    from hdmap.errors import Problem

    det = Detections(np.zeros(0, np.int64), np.array([], "<U1"), np.zeros(0),
                     np.zeros((0, 4)), np.zeros(0), {})
    w = [Problem("import.accuracy_from_dop", "h_acc from DOP", file="gnss.csv",
                 hint="record h_acc", severity="warning"),
         Problem("gnss.gap", "no fix for 9 s", row=3, severity="warning")]
    p = PerceivedSession("s1", "d1", np.zeros(0, np.int64), np.zeros((0, 3)),
                         np.zeros((0, 3, 3)), det, [], None, 0, 0, {"frames": 0}, {}, "day", w)
    assert decode_perceived(encode_perceived(p)).warnings == w
