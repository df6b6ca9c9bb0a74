"""Per-session clustering: many frames see the same object; DBSCAN turns their located
detections into one :class:`Observation` per object. Classes never merge; outliers drop."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from sklearn.cluster import DBSCAN

from hdmap.geo.geodesy import enu_from_geodetic, geodetic_from_enu
from hdmap.mapping.types import Observation, Params


def cluster_session(cls: ArrayLike, llh: ArrayLike, confidence: ArrayLike, frame: ArrayLike,
                    t_ns: ArrayLike, session_id: str, device_id: str, params: Params,
                    gnss_h_acc_m: float = 0.0,
                    camera_llh: ArrayLike | None = None) -> list[Observation]:
    """Located detections of one session -> observations.

    Args: (N,) class names, (N, 3) llh, (N,) confidence, (N,) frame index, (N,) t_ns;
    optional (N, 3) ``camera_llh`` of each detection's camera (gives ``view_en_m``).
    DBSCAN runs per class in a local ENU frame (metres) at the detections' first point, with
    the class's ``eps_m`` and ``min_samples``; a cluster must span at least ``min_samples``
    distinct frames (one frame cannot vote twice). Spread is the ENU covariance of the members.
    """
    c = np.asarray(cls).astype(str)
    p = np.asarray(llh, dtype=np.float64).reshape(-1, 3)
    conf = np.asarray(confidence, dtype=np.float64)
    fr = np.asarray(frame, dtype=np.int64)
    t = np.asarray(t_ns, dtype=np.int64)
    out: list[Observation] = []
    if len(c) == 0:
        return out
    origin = p[0]
    enu = enu_from_geodetic(p, origin)
    cam = None if camera_llh is None else enu_from_geodetic(
        np.asarray(camera_llh, dtype=np.float64).reshape(-1, 3), origin)
    for name in sorted(set(c.tolist())):
        idx = np.flatnonzero(c == name)
        min_samples = params.min_samples.get(name, 3)
        labels = DBSCAN(eps=params.eps_m.get(name, 1.5), min_samples=min_samples).fit_predict(
            enu[idx])
        found = {k: idx[labels == k] for k in sorted(set(labels.tolist()) - {-1})}
        found = {k: m for k, m in found.items() if len(np.unique(fr[m])) >= min_samples}
        if cam is not None:
            keep = one_per_object(list(found.values()), enu, cam, fr,
                                  params.split_merge_m.get(name, 0.0))
            found = {k: m for j, (k, m) in enumerate(found.items()) if j in keep}
        for k, m in found.items():
            mean = enu[m].mean(axis=0)
            cov = np.cov(enu[m].T) if len(m) > 1 else np.eye(3)
            lat, lon, h = geodetic_from_enu(mean, origin)
            out.append(Observation(
                obs_id=f"{session_id}:{name}:{k}", session_id=session_id, device_id=device_id,
                t_ns=int(np.median(t[m])), cls=name, llh=(float(lat), float(lon), float(h)),
                cov_enu_m2=tuple(tuple(float(x) for x in row) for row in cov),
                n_frames=len(np.unique(fr[m])), mean_confidence=float(conf[m].mean()),
                gnss_h_acc_m=gnss_h_acc_m, view_en_m=None if cam is None else (
                    float((enu[m, 0] - cam[m, 0]).mean()),
                    float((enu[m, 1] - cam[m, 1]).mean()))))
    return out


def one_per_object(groups: list[NDArray[np.int64]], enu: NDArray[np.float64],
                   cam: NDArray[np.float64], frame: NDArray[np.int64],
                   within_m: float, overlap: float = 0.2) -> set[int]:
    """One session's clusters of one class, with the splits of one object removed.

    Ground-plane ranging errs more the farther the object, so a session that approaches an
    object can leave two clusters of it: the far frames' detections metres from the near
    ones'. Two clusters within ``within_m`` of each other whose keyframes (nearly) never
    coincide are one object seen twice -- two objects side by side are seen in the same
    frames -- and only the one seen from closer (median camera range) is kept. Returns the
    indices of the groups kept."""
    if within_m <= 0 or len(groups) < 2:
        return set(range(len(groups)))
    rng = [float(np.median(np.linalg.norm(enu[m] - cam[m], axis=1))) for m in groups]
    order = np.argsort(rng, kind="stable")
    kept: list[NDArray[np.int64]] = []
    kept_idx: set[int] = set()
    for i in order:
        m = groups[int(i)]
        centre = enu[m].mean(axis=0)
        frames = set(frame[m].tolist())
        twin = False
        for k in kept:
            near = float(np.linalg.norm((enu[k].mean(axis=0) - centre)[:2])) <= within_m
            shared = len(frames & set(frame[k].tolist())) / max(min(len(frames),
                                                                     len(set(frame[k]))), 1)
            if near and shared <= overlap:
                twin = True
                break
        if not twin:
            kept.append(m)
            kept_idx.add(int(i))
    return kept_idx
