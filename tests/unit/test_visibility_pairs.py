"""``hdmap.geo.visibility.in_view`` finds every object-frame pair in one k-d tree query
between cameras and objects, with per-object ranges and the occluders tested per pair. It
replaced a loop over frames (one tree query and one pass over the frame's boxes each), which
cost most of a store's apply (the replay judges every session's views again). Checked here
against that loop, written out plainly, on random scenes with occluders: the same pairs, the
same depths and angles, the same counts."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from hdmap.geo.geodesy import geodetic_from_ned, ned_from_geodetic
from hdmap.geo.visibility import Occluders, frames_seeing, in_view

ORIGIN = np.array([51.0466, -114.0719, 1048.0])
K = np.array([[500.0, 0, 320], [0, 500.0, 180], [0, 0, 1]])
W, H = 640, 360
# camera axes (x right, y down, z forward) in body axes (x forward, y right, z down)
BODY_FROM_CAMERA = np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]])


def reference(obj_llh: np.ndarray, cam_llh: np.ndarray, R: np.ndarray,
              reach: np.ndarray, occ: Occluders | None, min_depth_m: float = 0.2,
              margin_px: float = 0.0) -> dict[tuple[int, int], tuple[float, float]]:
    """The former loop: per frame, the objects within its reach, projected, tested against
    each box of that frame in turn. {(object, frame): (depth m, off-axis rad)}."""
    obj_ned = ned_from_geodetic(obj_llh, cam_llh[0])
    cam_ned = ned_from_geodetic(cam_llh, cam_llh[0])
    out: dict[tuple[int, int], tuple[float, float]] = {}
    tree = cKDTree(obj_ned[:, :2])
    for f in range(len(cam_llh)):
        for i in tree.query_ball_point(cam_ned[f, :2], r=float(reach.max())):
            if np.hypot(*(obj_ned[i, :2] - cam_ned[f, :2])) > reach[i]:
                continue
            pc = (obj_ned[i] - cam_ned[f]) @ R[f]
            z = pc[2]
            if not min_depth_m <= z <= reach[i]:
                continue
            u, v = K[0, 0] * pc[0] / z + K[0, 2], K[1, 1] * pc[1] / z + K[1, 2]
            if not (margin_px <= u <= W - margin_px and margin_px <= v <= H - margin_px):
                continue
            hidden = False
            if occ is not None:
                pad = occ.fx * occ.position_sigma_m / max(z, 1.0)
                pad_v = occ.fx * max(occ.height_sigma_m, occ.position_sigma_m) / max(z, 1.0)
                for fr, b, d in zip(occ.frame, occ.box_xyxy, occ.depth_m, strict=True):
                    if fr == f and b[0] - pad <= u <= b[2] + pad and \
                            b[1] - pad_v <= v <= b[3] + pad_v and d < z - occ.margin_m:
                        hidden = True
            if not hidden:
                out[(i, f)] = (float(z), float(np.arctan2(np.hypot(pc[0], pc[1]), z)))
    return out


def scene(seed: int, n_obj: int = 300, n_cam: int = 60, boxes: bool = True
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, Occluders | None]:
    rng = np.random.default_rng(seed)
    cam_ned = np.column_stack([np.linspace(0, 300, n_cam), rng.normal(0, 2, n_cam),
                               np.full(n_cam, -1.5)])
    yaw = rng.uniform(-0.4, 0.4, n_cam) + np.where(rng.random(n_cam) < 0.2, np.pi, 0)
    R = np.stack([Rotation.from_euler("ZYX", [y, rng.normal(0, 0.03), rng.normal(0, 0.03)])
                  .as_matrix() @ BODY_FROM_CAMERA for y in yaw])
    obj_ned = np.column_stack([rng.uniform(-60, 360, n_obj), rng.uniform(-40, 40, n_obj),
                               rng.uniform(-4, 0, n_obj)])
    reach = rng.choice([25.0, 40.0, 60.0], n_obj)
    occ = None
    if boxes:
        n_box = 4 * n_cam
        frame = np.sort(rng.integers(0, n_cam, n_box))
        x0, y0 = rng.uniform(0, W, n_box), rng.uniform(0, H, n_box)
        box = np.column_stack([x0, y0, x0 + rng.uniform(20, 200, n_box),
                               y0 + rng.uniform(20, 150, n_box)])
        occ = Occluders(frame, box, rng.uniform(2, 40, n_box), fx=float(K[0, 0]))
    return (geodetic_from_ned(obj_ned, ORIGIN), geodetic_from_ned(cam_ned, ORIGIN), R, reach,
            occ)


@pytest.mark.parametrize(("seed", "boxes"), [(0, True), (1, True), (2, False), (3, True)])
def test_in_view_finds_the_pairs_the_frame_loop_found(seed: int, boxes: bool) -> None:
    obj, cam, R, reach, occ = scene(seed, boxes=boxes)
    want = reference(obj, cam, R, reach, occ)
    got = in_view(obj, cam, R, K, W, H, max_depth_m=reach, occluders=occ)
    pairs = list(zip(got.obj.tolist(), got.frame.tolist(), strict=True))
    assert len(want) > 200  # the scene sees plenty
    if boxes:  # and the boxes hide some of it
        assert len(reference(obj, cam, R, reach, None)) > len(want) + 20
    assert set(pairs) == set(want)
    assert pairs == sorted(pairs)  # by object, then frame
    np.testing.assert_allclose(got.z_m, [want[p][0] for p in pairs], rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.off_axis_rad, [want[p][1] for p in pairs], atol=1e-12)
    counts = frames_seeing(obj, cam, R, K, W, H, max_depth_m=reach, occluders=occ)
    expect = np.bincount([i for i, _ in want], minlength=len(obj))
    np.testing.assert_array_equal(counts, expect)
    for i, at in enumerate(got.per_object(len(obj))):
        assert (got.obj[at] == i).all() and at.stop - at.start == expect[i]


def test_blocks_of_frames_margins_and_depth_limits(monkeypatch: pytest.MonkeyPatch) -> None:
    import hdmap.geo.visibility as vis

    obj, cam, R, reach, occ = scene(5, n_cam=50)
    want = reference(obj, cam, R, reach, occ, min_depth_m=4.0, margin_px=30.0)
    assert len(want) < len(reference(obj, cam, R, reach, occ))
    for block in (7, 50, 2048):  # 7 does not divide 50: the last block is short
        monkeypatch.setattr(vis, "FRAMES_PER_BLOCK", block)
        got = in_view(obj, cam, R, K, W, H, min_depth_m=4.0, max_depth_m=reach,
                      margin_px=30.0, occluders=occ)
        pairs = list(zip(got.obj.tolist(), got.frame.tolist(), strict=True))
        assert pairs == sorted(want)
        np.testing.assert_allclose(got.z_m, [want[p][0] for p in pairs], rtol=0, atol=1e-9)


def test_occluders_must_come_sorted_by_frame() -> None:
    with pytest.raises(ValueError, match="sorted"):
        Occluders(np.array([2, 1]), np.zeros((2, 4)), np.ones(2))


def test_a_single_reach_and_empty_inputs() -> None:
    obj, cam, R, _, occ = scene(4, n_obj=80, n_cam=20)
    want = reference(obj, cam, R, np.full(len(obj), 40.0), occ)
    got = frames_seeing(obj, cam, R, K, W, H, max_depth_m=40.0, occluders=occ)
    np.testing.assert_array_equal(got, np.bincount([i for i, _ in want], minlength=len(obj)))
    empty = in_view(np.zeros((0, 3)), cam, R, K, W, H)
    assert len(empty.obj) == 0 and empty.per_object(0) == []
    assert frames_seeing(obj, np.zeros((0, 3)), np.zeros((0, 3, 3)), K, W, H).sum() == 0
