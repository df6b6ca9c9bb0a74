"""Gravity-aligned detection: a phone mounted with a roll (a crooked windscreen mount) sees
the street rotated, and a detector trained on upright streets finds less in it and draws
wider boxes whose bottom edge is not the object's foot. The frame is turned about the
principal point until the horizon is level, detected and ranged there as a virtual camera
that differs from the real one by a rotation about its optical axis only (so depth Z is the
same in both), and the boxes are mapped back into the real image.

Frames: camera OpenCV (x right, y down, z forward); ``ned_from_camera`` into local NED. For
a pinhole camera the image of a rotation about the optical axis is the affine map
``K Rz(theta)^T K^-1``; a camera with lens distortion is not turned (the map would not be
affine)."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]


def level_roll(ned_from_camera: F64) -> float:
    """The rotation ``theta`` (radians) about the camera's optical axis that makes its x axis
    horizontal with y pointing down: ``ned_from_camera @ rot_z(theta)`` is the level camera."""
    R = np.asarray(ned_from_camera, dtype=np.float64)
    return float(np.arctan2(-R[2, 0], R[2, 1]))


def _rz(theta: float) -> F64:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def level_camera(ned_from_camera: F64, theta: float) -> F64:
    """``ned_from_camera`` of the virtual, level camera."""
    return np.asarray(ned_from_camera, dtype=np.float64) @ _rz(theta)


def level_affine(K: F64, theta: float) -> F64:
    """(2, 3) forward map from real pixels to the level camera's pixels."""
    H = K @ _rz(theta).T @ np.linalg.inv(K)
    return np.asarray(H[:2], np.float64)


def warp_level(img: NDArray[np.uint8], A: F64) -> NDArray[np.uint8]:
    """The image as the level camera sees it (uncovered corners black)."""
    h, w = img.shape[:2]
    out = cv2.warpAffine(img, A, (w, h), flags=cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return np.asarray(out, dtype=np.uint8)


def boxes_to_real(xyxy: NDArray[np.floating], A: F64) -> F64:
    """(N, 4) boxes of the level image -> (N, 4) boxes of the real image: the axis-aligned
    bounds of the mapped corners (their centre is the mapped centre)."""
    b = np.asarray(xyxy, dtype=np.float64).reshape(-1, 4)
    inv = cv2.invertAffineTransform(A)
    corners = np.stack([b[:, [0, 1]], b[:, [2, 1]], b[:, [2, 3]], b[:, [0, 3]]], axis=1)
    real = corners @ inv[:, :2].T + inv[:, 2]
    return np.column_stack([real[..., 0].min(1), real[..., 1].min(1), real[..., 0].max(1),
                            real[..., 1].max(1)])
