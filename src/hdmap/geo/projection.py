"""Pixel + depth -> camera point (the paper's equation 1) -> geodetic position (``locate``)."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from hdmap.geo._kernels import locate_per_point
from hdmap.geo.geodesy import (
    ecef_from_geodetic,
    ecef_from_ned_rotation,
    geodetic_from_ecef,
)

F64 = NDArray[np.float64]


def camera_from_pixel(pixels: ArrayLike, depth_m: ArrayLike, K: ArrayLike) -> F64:
    """(N, 2) pixels [u right, v down] and (N,) depth Z (metres along the optical axis)
    -> (N, 3) camera-frame points (OpenCV: x right, y down, z forward), metres.

    X = (u - cx) Z / fx, Y = (v - cy) Z / fy, Z = depth (pixels already undistorted).
    """
    px = np.asarray(pixels, dtype=np.float64)
    z = np.asarray(depth_m, dtype=np.float64)
    k = np.asarray(K, dtype=np.float64)
    out = np.empty((*px.shape[:-1], 3))
    out[..., 0] = (px[..., 0] - k[0, 2]) * z / k[0, 0]
    out[..., 1] = (px[..., 1] - k[1, 2]) * z / k[1, 1]
    out[..., 2] = z
    return out


def undistort_pixels(pixels: ArrayLike, K: ArrayLike, model: str,
                     coefficients: tuple[float, ...] | list[float]) -> F64:
    """(N, 2) distorted pixels -> (N, 2) undistorted pixels in the same camera matrix ``K``.

    ``model``: ``none``, ``radtan`` (OpenCV k1, k2, p1, p2[, k3...]) or ``fisheye`` (k1..k4).
    """
    px = np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
    k = np.asarray(K, dtype=np.float64)
    if model == "none" or not coefficients:
        return px.reshape(-1, 2)
    d = np.asarray(coefficients, dtype=np.float64)
    if model == "radtan":
        out = cv2.undistortPoints(px, k, d, P=k)
    elif model == "fisheye":
        out = cv2.fisheye.undistortPoints(px, k, d[:4], P=k)
    else:
        raise ValueError(f"unknown distortion model {model!r}")
    return np.asarray(out, dtype=np.float64).reshape(-1, 2)


def locate(pixels: ArrayLike, depth_m: ArrayLike, K: ArrayLike, ned_from_camera: ArrayLike,
           origin_llh: ArrayLike) -> F64:
    """Geodetic position of N detections. Stable public entry point.

    Args:
        pixels: (N, 2) box centres [u right, v down] in pixels, already undistorted.
        depth_m: (N,) depth Z along the camera's optical axis, metres.
        K: (3, 3) intrinsics matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]].
        ned_from_camera: (3, 3) or (N, 3, 3) rotation camera (OpenCV) -> local NED at the
            camera position.
        origin_llh: (3,) or (N, 3) camera position: latitude deg, longitude deg, ellipsoidal
            height m (WGS84).

    Returns:
        (N, 3) latitude deg, longitude deg, ellipsoidal height m (WGS84).
    """
    R = np.asarray(ned_from_camera, dtype=np.float64)
    o = np.asarray(origin_llh, dtype=np.float64)
    if o.ndim == 1:
        # one origin: fold camera -> NED -> ECEF into a single 3x3 (cheap per point)
        cam = camera_from_pixel(pixels, depth_m, K)
        M = ecef_from_ned_rotation(o[0], o[1]) @ R if R.ndim == 2 else np.einsum(
            "ij,njk->nik", ecef_from_ned_rotation(o[0], o[1]), R)
        off = cam @ M.T if M.ndim == 2 else np.einsum("nij,nj->ni", M, cam)
        return geodetic_from_ecef(ecef_from_geodetic(o) + off)
    # per-point origins (the pipeline's case): one fused compiled loop
    z = np.ascontiguousarray(depth_m, dtype=np.float64).reshape(-1)
    if R.ndim == 2:
        R = np.broadcast_to(R, (len(z), 3, 3))
    return locate_per_point(np.ascontiguousarray(pixels, dtype=np.float64).reshape(-1, 2), z,
                            np.ascontiguousarray(K, dtype=np.float64),
                            np.ascontiguousarray(R), np.ascontiguousarray(o))
