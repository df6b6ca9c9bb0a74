"""Matching observations to HD-map objects with a KD-tree per class (never all pairs)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from hdmap.geo.geodesy import enu_from_geodetic
from hdmap.mapping.types import MapObject, Observation, Params

F64 = NDArray[np.float64]


@dataclass(slots=True)
class _ClassIndex:
    ids: NDArray[np.str_]
    enu: F64
    tree: cKDTree


class MapIndex:
    """Active map objects indexed per class in a local ENU frame at ``origin`` (llh).

    ``horizontal`` (default): distances are east-north only. Phone heights are several metres
    off in a street canyon, and a landmark's map height says little about where on it a
    detector's box centre lands, so heights do not decide matches.
    """

    def __init__(self, objects: Sequence[MapObject], origin: F64 | None = None,
                 horizontal: bool = True) -> None:
        self.dims = 2 if horizontal else 3
        active = [o for o in objects if o.status == "active"]
        llh = np.array([o.llh for o in active], dtype=np.float64).reshape(-1, 3)
        self.origin = origin if origin is not None else (
            llh[0] if len(llh) else np.zeros(3))
        enu = enu_from_geodetic(llh, self.origin) if len(llh) else np.empty((0, 3))
        cls = np.array([o.cls for o in active])
        ids = np.array([o.object_id for o in active])
        self.by_class: dict[str, _ClassIndex] = {}
        for name in sorted(set(cls.tolist())):
            m = cls == name
            self.by_class[name] = _ClassIndex(ids[m], enu[m], cKDTree(enu[m, :self.dims]))

    @classmethod
    def from_enu(cls, ids: NDArray[np.str_], classes: NDArray[np.str_], enu: F64,
                 origin: F64, horizontal: bool = True) -> MapIndex:
        """An index from objects already in ENU metres at ``origin`` (skips llh conversion)."""
        index = cls([], origin, horizontal)
        for name in sorted(set(classes.tolist())):
            m = classes == name
            index.by_class[name] = _ClassIndex(ids[m], enu[m], cKDTree(enu[m, :index.dims]))
        return index

    def match_enu(self, cls: str, enu: F64, radius_m: float) -> tuple[NDArray[np.str_], F64]:
        """Nearest same-class object within ``radius_m`` of each (N, 3) ENU point: ids ('' when
        none) and distances (inf when none)."""
        ix = self.by_class.get(cls)
        n = len(enu)
        if ix is None or n == 0:
            return np.full(n, "", dtype=object).astype(str), np.full(n, np.inf)
        d, j = ix.tree.query(enu[:, :self.dims], k=1, distance_upper_bound=radius_m)
        ok = np.isfinite(d)
        ids = np.full(n, "", dtype=ix.ids.dtype)
        ids[ok] = ix.ids[j[ok]]
        return ids, d


def match(observations: Sequence[Observation], index: MapIndex,
          params: Params) -> list[str | None]:
    """Algorithm 1's matching: the nearest same-class map object within the class's distance
    threshold, or ``None``. With ``params.gating == "mahalanobis"`` the candidates within the
    threshold are ranked by Mahalanobis distance under the observation's spread plus the
    phone's reported GNSS horizontal accuracy, and must lie within ``mahalanobis_gate`` sigma.
    """
    out: list[str | None] = [None] * len(observations)
    by_cls: dict[str, list[int]] = {}
    for i, o in enumerate(observations):
        by_cls.setdefault(o.cls, []).append(i)
    for cls, rows in by_cls.items():
        llh = np.array([observations[i].llh for i in rows])
        enu = enu_from_geodetic(llh, index.origin)
        radius = params.match_radius(cls)
        if params.gating == "euclidean":
            ids, _ = index.match_enu(cls, enu, radius)
            for r, oid in zip(rows, ids, strict=True):
                out[r] = str(oid) or None
            continue
        ix = index.by_class.get(cls)
        if ix is None:
            continue
        k = index.dims
        for r, p, near in zip(rows, enu, ix.tree.query_ball_point(enu[:, :k], r=radius),
                              strict=True):
            if not near:
                continue
            o = observations[r]
            S = (np.array(o.cov_enu_m2) + np.diag([o.gnss_h_acc_m**2] * 2 + [0.0]))[:k, :k]
            S_inv = np.linalg.inv(S + 1e-6 * np.eye(k))
            d = ix.enu[near, :k] - p[:k]
            m2 = np.einsum("ni,ij,nj->n", d, S_inv, d)
            best = int(np.argmin(m2))
            if m2[best] <= params.mahalanobis_gate**2:
                out[r] = str(ix.ids[near[best]])
    return out
