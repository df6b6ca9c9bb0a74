"""Plain encodings of engine types for storage (JSON payloads and npz blobs)."""

from __future__ import annotations

import io
import json
from dataclasses import asdict
from typing import Any

import numpy as np

from hdmap.mapping.types import Candidate, MapObject, Observation, ViewTrack

VIEW_ARRAYS = ("position_llh", "ned_from_camera", "K", "occ_frame", "occ_box_xyxy",
               "occ_depth_m")


def observation_payload(o: Observation) -> dict[str, Any]:
    d = asdict(o)
    d["llh"] = list(o.llh)
    d["cov_enu_m2"] = [list(r) for r in o.cov_enu_m2]
    d["view_en_m"] = None if o.view_en_m is None else list(o.view_en_m)
    return d


def observation_from(d: dict[str, Any]) -> Observation:
    return Observation(
        obs_id=d["obs_id"], session_id=d["session_id"], device_id=d["device_id"],
        t_ns=int(d["t_ns"]), cls=d["cls"], llh=(float(d["llh"][0]), float(d["llh"][1]),
                                                 float(d["llh"][2])),
        cov_enu_m2=tuple(tuple(float(x) for x in r) for r in d["cov_enu_m2"]),
        n_frames=int(d["n_frames"]), mean_confidence=float(d["mean_confidence"]),
        gnss_h_acc_m=float(d["gnss_h_acc_m"]),
        view_en_m=None if d.get("view_en_m") is None else (float(d["view_en_m"][0]),
                                                           float(d["view_en_m"][1])))


def candidate_from(d: dict[str, Any]) -> Candidate:
    return Candidate(observation_from(d))


def encode_views(v: ViewTrack | None) -> bytes | None:
    if v is None:
        return None
    buf = io.BytesIO()
    np.savez(buf, width=np.int64(v.width), height=np.int64(v.height),
             max_range_m=np.float64(v.max_range_m), light=np.str_(v.light),
             **{k: getattr(v, k) for k in VIEW_ARRAYS})
    return buf.getvalue()


def decode_views(b: bytes | None) -> ViewTrack | None:
    if b is None:
        return None
    z = np.load(io.BytesIO(b))
    return ViewTrack(z["position_llh"], z["ned_from_camera"], z["K"], int(z["width"]),
                     int(z["height"]), z["occ_frame"], z["occ_box_xyxy"], z["occ_depth_m"],
                     float(z["max_range_m"]),
                     str(z["light"]) if "light" in z.files else "day")


def object_row(o: MapObject, revision: int) -> dict[str, Any]:
    """Bind parameters of a map object row: columns, session lists as JSON text, lat / lon /
    h, and the revision (``rev``)."""
    return {"object_id": o.object_id, "cls": o.cls, "status": o.status,
            "first_seen_ns": o.first_seen_ns, "last_seen_ns": o.last_seen_ns,
            "support": o.support, "misses": o.misses, "seen_by": json.dumps(sorted(o.seen_by)),
            "missed_by": json.dumps(sorted(o.missed_by)), "lat": o.llh[0], "lon": o.llh[1],
            "h": o.llh[2], "existence_llr": o.existence_llr, "rev": revision}


def object_from(r: dict[str, Any], llh: tuple[float, float, float]) -> MapObject:
    return MapObject(r["object_id"], r["cls"], llh, r["status"], r["first_seen_ns"],
                     r["last_seen_ns"], int(r["support"]), int(r["misses"]),
                     frozenset(r["seen_by"]), frozenset(r["missed_by"]),
                     float(r.get("existence_llr") or 0.0))
