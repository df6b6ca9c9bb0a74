"""Frame poses of a :class:`~hdmap.bundle.model.Session`: each frame's camera position
(geodetic) and ``ned_from_camera``, with usability and the reason when unusable (a
:class:`~hdmap.ports.FramePoses`; the pose fusion of the pipeline, out of the pure ``geo``)."""

from __future__ import annotations

import datetime as dt
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hdmap.bundle.model import GnssTrack, Session
from hdmap.errors import BundleError, Problem
from hdmap.geo.frames import body_from_camera, declination_deg, ned_from_body, true_from_magnetic
from hdmap.geo.level import (
    LevelOptions,
    Tilt,
    estimate_tilt,
    gnss_velocity_ned,
    gyro_smoothed,
    levelled,
)
from hdmap.geo.tracks import interpolate_positions, slerp_rotations
from hdmap.ports import FramePoses

F64 = NDArray[np.float64]


def frame_poses(session: Session, provider_preference: tuple[str, ...] = ("GPS", "FLP", "NLP"),
                max_gap_s: float = 2.0, attitude_max_gap_s: float = 1.0,
                declination: float | None = None,
                level: LevelOptions | None = None) -> FramePoses:
    """Time-align GNSS and attitude to the frames of ``session``.

    The heading is corrected from magnetic to true north with the WMM declination at the
    session's median position and date unless the attitude is already true-north referenced
    (``declination`` overrides the model).
    """
    missing = [name for name, part in (("frames", session.frames), ("GNSS", session.gnss),
                                       ("orientation", session.attitude)) if part is None]
    if missing:
        raise BundleError(Problem(
            "bundle.not_processable", f"the recording has no {' and no '.join(missing)}: "
            "frame poses need frames, GNSS and orientation", file=session.path or None,
            hint="upload a session bundle with camera frames (a bare GnssLogger or Sensor "
                 "Logger log can be validated and inspected, not mapped)"))
    assert session.frames is not None and session.gnss is not None
    assert session.attitude is not None
    frames = session.frames
    gnss = session.gnss.preferred(provider_preference)
    order = np.argsort(gnss.t_ns, kind="stable")
    llh = np.column_stack([gnss.lat_deg, gnss.lon_deg, np.nan_to_num(gnss.height_m)])[order]
    pos = interpolate_positions(gnss.t_ns[order], llh, frames.t_ns, int(max_gap_s * 1e9))
    att = session.attitude
    a_order = np.argsort(att.t_ns, kind="stable")
    R_nb = ned_from_body(att.values[a_order], att.convention)
    if level is not None and session.gyro is not None and len(session.gyro) > 1:
        g_order = np.argsort(session.gyro.t_ns, kind="stable")
        smooth = gyro_smoothed(att.t_ns[a_order], R_nb, session.gyro.t_ns[g_order],
                               session.gyro.xyz[g_order], level.smooth_s)
        R_nb = R_nb if smooth is None else smooth
    rot = slerp_rotations(att.t_ns[a_order], R_nb, frames.t_ns, int(attitude_max_gap_s * 1e9))
    decl = 0.0
    if att.heading_reference == "magnetic":
        if declination is None and len(gnss):
            decl = declination_deg(float(np.median(gnss.lat_deg)), float(np.median(gnss.lon_deg)),
                                   float(np.nanmedian(llh[:, 2])) if len(llh) else 0.0,
                                   _session_date(session, int(np.median(gnss.t_ns))))
        elif declination is not None:
            decl = declination
    camera_doc = session.manifest.get("camera")
    camera: dict[str, Any] = camera_doc if isinstance(camera_doc, dict) else {}
    try:
        b_c = body_from_camera(camera.get("mount", "portrait"), camera.get("body_from_camera"))
    except ValueError as exc:
        raise BundleError(Problem("manifest.bad_mount", str(exc), file="manifest.json",
                                  hint="camera.mount is portrait, landscape_left, "
                                       "landscape_right or matrix")) from exc
    ned_from_cam = true_from_magnetic(decl) @ rot.values @ b_c
    tilt = _tilt(session, gnss, R_nb, att.t_ns[a_order], decl, attitude_max_gap_s, level)
    if tilt is not None:
        ned_from_cam = levelled(ned_from_cam, tilt.at(frames.t_ns))
    reason = np.where(pos.reason != "", np.char.add("gnss_", pos.reason),
                      np.where(rot.reason != "", np.char.add("attitude_", rot.reason), ""))
    return FramePoses(t_ns=frames.t_ns, position_llh=pos.values, ned_from_camera=ned_from_cam,
                      usable=pos.usable & rot.usable, reason=reason, declination_deg=decl,
                      tilt_deg=None if tilt is None else (
                          float(np.degrees(np.median(tilt.theta_ne_rad[:, 0]))),
                          float(np.degrees(np.median(tilt.theta_ne_rad[:, 1])))))


def _tilt(session: Session, gnss: GnssTrack, R_nb: F64, att_t_ns: NDArray[np.int64],
          decl: float, max_gap_s: float, level: LevelOptions | None) -> Tilt | None:
    """The attitude's tilt error from the accelerometer and GNSS velocity (None: not asked
    for, no accelerometer with gravity, or no estimate)."""
    acc = session.accel
    if level is None or acc is None or not acc.with_gravity or len(acc) < 10 or len(gnss) < 2:
        return None
    order = np.argsort(acc.t_ns, kind="stable")
    rot = slerp_rotations(att_t_ns, R_nb, acc.t_ns[order], int(max_gap_s * 1e9))
    R = true_from_magnetic(decl) @ rot.values
    ok = rot.usable
    o = np.argsort(gnss.t_ns, kind="stable")
    v = gnss_velocity_ned(gnss.t_ns[o], gnss.lat_deg[o], gnss.lon_deg[o], gnss.speed_mps[o],
                          gnss.bearing_deg[o])
    return estimate_tilt(acc.t_ns[order][ok], acc.xyz[order][ok], R[ok], gnss.t_ns[o], v, level)


def _session_date(session: Session, t_ns: int) -> dt.date:
    return dt.datetime.fromtimestamp(t_ns / 1e9, tz=dt.UTC).date()
