"""A :class:`hdmap.pipeline.PerceivedSession` as bytes (an ``.npz``: the arrays, and one JSON
document for the observations and counts) and back, bit for bit: what the perception stage
stores for the mapping stage."""

from __future__ import annotations

import io
import json

import numpy as np

from hdmap.errors import BundleError, Problem
from hdmap.pipeline.run import PerceivedSession
from hdmap.ports import Detections
from hdmap.store.codec import observation_from, observation_payload

FORMAT = "hdmap.perceived/1"


def encode_perceived(p: PerceivedSession) -> bytes:
    doc = {"format": FORMAT, "session_id": p.session_id, "device_id": p.device_id,
           "width": p.width, "height": p.height, "counts": p.counts, "timings_s": p.timings_s,
           "light": p.light, "warnings": [w.to_dict() for w in p.warnings],
           "observations": [observation_payload(o) for o in p.observations],
           "det_meta": {k: v for k, v in p.det.meta.items() if _jsonable(v)}}
    arrays = {"key_t_ns": p.key_t_ns, "key_position_llh": p.key_position_llh,
              "key_ned_from_camera": p.key_ned_from_camera, "det_frame": p.det.frame,
              "det_cls": p.det.cls.astype("<U32"), "det_confidence": p.det.confidence,
              "det_box_xyxy": p.det.box_xyxy, "det_depth_m": p.det.depth_m}
    if p.K is not None:
        arrays["K"] = p.K
    buf = io.BytesIO()
    arrays["doc"] = np.frombuffer(json.dumps(doc).encode(), np.uint8)
    np.savez(buf, **arrays)  # type: ignore[arg-type]
    return buf.getvalue()


def decode_perceived(data: bytes) -> PerceivedSession:
    try:
        z = np.load(io.BytesIO(data), allow_pickle=False)
        doc = json.loads(z["doc"].tobytes().decode())
    except (ValueError, KeyError, OSError) as exc:
        raise BundleError(Problem("perceived.unreadable", f"stored perception output is not "
                                  f"readable: {exc}", hint="retry the job: perception runs "
                                  "again")) from exc
    if doc.get("format") != FORMAT:
        raise BundleError(Problem("perceived.unknown_format", f"stored perception output has "
                                  f"format {doc.get('format')!r}, not {FORMAT}",
                                  hint="retry the job: perception runs again"))
    det = Detections(z["det_frame"].astype(np.int64), z["det_cls"], z["det_confidence"],
                     z["det_box_xyxy"], z["det_depth_m"], dict(doc.get("det_meta", {})))
    return PerceivedSession(
        doc["session_id"], doc["device_id"], z["key_t_ns"].astype(np.int64),
        z["key_position_llh"], z["key_ned_from_camera"], det,
        [observation_from(o) for o in doc["observations"]], z.get("K", None),
        int(doc["width"]), int(doc["height"]), {k: int(v) for k, v in doc["counts"].items()},
        {k: float(v) for k, v in doc["timings_s"].items()}, str(doc.get("light", "day")),
        [Problem(**w) for w in doc.get("warnings", [])])


def _jsonable(v: object) -> bool:
    try:
        json.dumps(v)
    except (TypeError, ValueError):
        return False
    return True
