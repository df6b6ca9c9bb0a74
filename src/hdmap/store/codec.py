"""Plain encodings of engine types for storage (JSON payloads and npz blobs)."""

from __future__ import annotations

import io
import json
from collections.abc import Iterable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from hdmap.mapping.types import Candidate, MapObject, Observation, ViewTrack

VIEW_ARRAYS = ("position_llh", "ned_from_camera", "K", "occ_frame", "occ_box_xyxy",
               "occ_depth_m")


def observation_payload(o: Observation) -> dict[str, Any]:
    # field by field: dataclasses.asdict's deep copy cost a tenth of an incremental apply
    return {"obs_id": o.obs_id, "session_id": o.session_id, "device_id": o.device_id,
            "t_ns": o.t_ns, "cls": o.cls, "llh": list(o.llh),
            "cov_enu_m2": [list(r) for r in o.cov_enu_m2], "n_frames": o.n_frames,
            "mean_confidence": o.mean_confidence, "gnss_h_acc_m": o.gnss_h_acc_m,
            "view_en_m": None if o.view_en_m is None else list(o.view_en_m)}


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


CANDIDATE_CACHE_SIZE = 100_000  # decoded candidates a process keeps (about 1 kB each)
_decoded: dict[str, Candidate] = {}


def cached_candidates(payloads: Iterable[str]) -> list[Candidate]:
    """Candidates from their stored JSON payloads, each text parsed once a process: the
    pending pile an incremental apply re-reads grows with the sessions, and a stored
    candidate never changes, so most rows cost a dictionary lookup, not a parse. Keyed by
    the payload itself (not the observation id: two stores of one process may hold the same
    id with other contents). Bounded: emptied when full."""
    out: list[Candidate] = []
    for payload in payloads:
        c = _decoded.get(payload)
        if c is None:
            c = candidate_from(json.loads(payload))
            if len(_decoded) >= CANDIDATE_CACHE_SIZE:
                _decoded.clear()
            _decoded[payload] = c
        out.append(c)
    return out


VIEWS_MAGIC = b"HDV1"  # raw arrays after a JSON header; older rows hold npz (b"PK")


def encode_views(v: ViewTrack | None) -> bytes | None:
    """A view track as bytes: ``HDV1``, the header's length (4 bytes, little-endian), a JSON
    header (sizes, light, and per array its dtype and shape), then the arrays' raw bytes in
    that order (decoding is a few ``numpy.frombuffer`` calls, not an npz's zip)."""
    if v is None:
        return None
    arrays = [np.ascontiguousarray(getattr(v, k)) for k in VIEW_ARRAYS]
    head = json.dumps({"width": int(v.width), "height": int(v.height),
                       "max_range_m": float(v.max_range_m), "light": v.light,
                       "arrays": [[a.dtype.str, list(a.shape)] for a in arrays]}).encode()
    return b"".join([VIEWS_MAGIC, len(head).to_bytes(4, "little"), head,
                     *(a.tobytes() for a in arrays)])


def decode_views(b: bytes | None) -> ViewTrack | None:
    if b is None:
        return None
    if not b.startswith(VIEWS_MAGIC):
        return _decode_npz_views(b)
    n = int.from_bytes(b[4:8], "little")
    head = json.loads(b[8:8 + n])
    at = 8 + n
    arrays = []
    for dtype, shape in head["arrays"]:
        dt = np.dtype(dtype)
        count = int(np.prod(shape)) if shape else 1
        arrays.append(np.frombuffer(b, dt, count, at).reshape(shape))
        at += count * dt.itemsize
    pos, ned, k, occ_frame, occ_box, occ_depth = arrays
    return ViewTrack(pos, ned, k, int(head["width"]), int(head["height"]), occ_frame,
                     occ_box, occ_depth, float(head["max_range_m"]), str(head["light"]))


def _decode_npz_views(b: bytes) -> ViewTrack:
    z = np.load(io.BytesIO(b))
    return ViewTrack(z["position_llh"], z["ned_from_camera"], z["K"], int(z["width"]),
                     int(z["height"]), z["occ_frame"], z["occ_box_xyxy"], z["occ_depth_m"],
                     float(z["max_range_m"]),
                     str(z["light"]) if "light" in z.files else "day")


def object_row(o: MapObject, revision: int) -> dict[str, Any]:
    """Bind parameters of a map object row: columns, lat / lon / h, and the revision
    (``rev``); its session sets are rows of their own (:func:`session_rows`)."""
    return {"object_id": o.object_id, "cls": o.cls, "status": o.status,
            "first_seen_ns": o.first_seen_ns, "last_seen_ns": o.last_seen_ns,
            "support": o.support, "misses": o.misses, "lat": o.llh[0], "lon": o.llh[1],
            "h": o.llh[2], "existence_llr": o.existence_llr, "rev": revision}


def with_sessions(objects: Iterable[MapObject], rows: Iterable[Sequence[Any]]
                  ) -> list[MapObject]:
    """``objects`` with their session sets made of ``rows`` (object_id, kind, session_id)
    of ``object_sessions`` (an object without rows: empty sets)."""
    sets: dict[tuple[str, str], set[str]] = {}
    for oid, kind, sid in rows:
        sets.setdefault((str(oid), str(kind)), set()).add(str(sid))
    return [replace(o, seen_by=frozenset(sets.get((o.object_id, "seen"), ())),
                    missed_by=frozenset(sets.get((o.object_id, "missed"), ())))
            for o in objects]


def session_rows(objects: Iterable[MapObject]) -> list[tuple[str, str, str]]:
    """(object_id, kind, session_id) of the ``object_sessions`` table: one row per session
    that saw (``seen``) or missed (``missed``) each object."""
    return [(o.object_id, kind, s) for o in objects
            for kind, sessions in (("seen", o.seen_by), ("missed", o.missed_by))
            for s in sorted(sessions)]


def object_from(r: dict[str, Any], llh: tuple[float, float, float]) -> MapObject:
    return MapObject(r["object_id"], r["cls"], llh, r["status"], r["first_seen_ns"],
                     r["last_seen_ns"], int(r["support"]), int(r["misses"]),
                     frozenset(r["seen_by"]), frozenset(r["missed_by"]),
                     float(r.get("existence_llr") or 0.0))
