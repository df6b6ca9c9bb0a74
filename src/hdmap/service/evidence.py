"""Evidence images in the blob store, beside the perception output (issue 28).

Per session, under ``evidence/<session>/``:

* ``<name>.jpg``: the images :func:`hdmap.pipeline.evidence.collect_evidence` made while
  perceiving (``crop-N``, ``key-N``, ``view-N``) and the missed views the mapping stage drew
  (``miss-N``);
* ``index.json``: the observations (id, class, llh, ``t_ns``, ``range_m``, confidence, crop
  and keyframe names), the views (keyframe position, time, scale) and each image's size;
* ``misses.json``: per object the session counted a miss of, the view drawn and why the pass
  counted (in range, in view, not occluded).

:func:`change_evidence` answers ``GET /v1/changes/{id}/evidence``: for an add, keep or move,
the observations of the same class within the class's match radius of the change's position
in the sessions behind it; for a delete, the missed views of the sessions that missed the
object. :func:`reap_evidence` removes a session's evidence once its index is older than
``HDMAP_EVIDENCE_DAYS``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from hdmap.errors import RequestError
from hdmap.geo.geodesy import enu_from_geodetic
from hdmap.geo.visibility import Occluders, in_view
from hdmap.mapping.history import Change
from hdmap.mapping.types import MapObject, Params, ViewTrack
from hdmap.pipeline.evidence import EvidenceSet, miss_image, project_miss
from hdmap.pipeline.run import PerceivedSession, SessionResult
from hdmap.ports import MapHistory, Region
from hdmap.service.context import AppContext

log = logging.getLogger("hdmap.evidence")

FORMAT = "hdmap.evidence/1"
PREFIX = "evidence/"
#: an image's key in its URL: ``<session>.<name>`` (``/v1/evidence/<key>.jpg``)
KEY = re.compile(r"^(?P<sid>[A-Za-z0-9][A-Za-z0-9._-]{0,63})\.(?P<name>(crop|key|view|miss)"
                 r"-[0-9]{1,7})$")


def image_key(session_id: str, name: str) -> str:
    return f"{PREFIX}{session_id}/{name}.jpg"


def index_key(session_id: str) -> str:
    return f"{PREFIX}{session_id}/index.json"


def misses_key(session_id: str) -> str:
    return f"{PREFIX}{session_id}/misses.json"


def store_perceived(ctx: AppContext, p: PerceivedSession) -> int:
    """Store the evidence images and index of a perceived session (none when evidence is
    off); the bytes stored."""
    ev = p.evidence
    if ev is None:
        return 0
    total = 0
    for name, data in ev.images.items():
        ctx.blobs.put_bytes(image_key(p.session_id, name), data)
        total += len(data)
    doc = index_doc(ev, p)
    data = json.dumps(doc).encode()
    ctx.blobs.put_bytes(index_key(p.session_id), data)  # last: a reader finds complete sets
    return total + len(data)


def index_doc(ev: EvidenceSet, p: PerceivedSession) -> dict[str, Any]:
    return {"format": FORMAT, "session_id": ev.session_id, "created_ns": time.time_ns(),
            "width": p.width, "height": p.height, "observations": ev.observations,
            "views": ev.views, "sizes": {k: list(v) for k, v in ev.sizes.items()}}


def load_index(ctx: AppContext, session_id: str) -> dict[str, Any] | None:
    return _load_json(ctx, index_key(session_id))


class DocCache:
    """The evidence documents the API reads, kept ``ttl_s`` (a session's index is written
    once, when it is perceived; its misses once, when it is mapped), at most ``size``; a
    document not found is not kept (it may be written a moment later). One per process."""

    def __init__(self, ttl_s: float = 300.0, size: int = 2048) -> None:
        self.ttl_s, self.size = ttl_s, size
        self._docs: dict[str, tuple[float, dict[str, Any]]] = {}
        self._lock = threading.Lock()

    def get(self, ctx: AppContext, key: str) -> dict[str, Any] | None:
        now = time.monotonic()
        with self._lock:
            hit = self._docs.get(key)
        if hit is not None and now - hit[0] < self.ttl_s:
            return hit[1]
        doc = _load_json(ctx, key)
        if doc is not None:
            with self._lock:
                if len(self._docs) >= self.size:
                    self._docs.clear()
                self._docs[key] = (now, doc)
        return doc


DOCS = DocCache()


def _load_json(ctx: AppContext, key: str) -> dict[str, Any] | None:
    try:
        doc = json.loads(ctx.blobs.get_bytes(key))
    except KeyError:
        return None
    except ValueError:
        log.warning("evidence document %s is not JSON; ignored", key)
        return None
    return doc if isinstance(doc, dict) and doc.get("format") == FORMAT else None


def store_misses(ctx: AppContext, result: SessionResult, region: Region,
                 params: Params, max_misses: int = 200) -> int:
    """After the mapping stage: for each object this session counted a miss of (its id in
    the object's ``missed_by``), draw where it should have been on the view nearest the
    pass's closest keyframe and store it with why the pass counted. The number drawn."""
    sid = result.session_id
    idx = load_index(ctx, sid)
    views = result.views
    if idx is None or views is None or not idx.get("views"):
        return 0
    missed = [o for o in ctx.map_store.objects_in(region) if sid in o.missed_by]
    if not missed:
        return 0
    drawn = draw_misses(ctx, idx, missed, views, params, max_misses)
    ctx.blobs.put_bytes(misses_key(sid), json.dumps(
        {"format": FORMAT, "session_id": sid, "misses": drawn}).encode())
    return len(drawn)


def draw_misses(ctx: AppContext, idx: dict[str, Any], missed: list[MapObject],
                views: ViewTrack, params: Params, max_misses: int) -> dict[str, Any]:
    sid = str(idx["session_id"])
    llh = np.array([o.llh for o in missed], dtype=np.float64)
    reach = np.array([min(params.visible_range_m.get(o.cls, 40.0), views.max_range_m)
                      for o in missed])
    occ = None if not len(views.occ_frame) else Occluders(
        views.occ_frame, views.occ_box_xyxy, views.occ_depth_m, fx=float(views.K[0, 0]))
    pairs = in_view(llh, views.position_llh, views.ned_from_camera, views.K, views.width,
                    views.height, max_depth_m=reach, occluders=occ)
    keys = np.array([int(v["key"]) for v in idx["views"]], dtype=np.int64)
    stored = np.isin(pairs.frame, keys)
    order = []
    for j, at in enumerate(pairs.per_object(len(missed))):
        seen = np.flatnonzero(stored[at]) + at.start  # the pass's keyframes kept as views
        if len(seen):  # the nearest of them
            k = int(seen[np.argmin(pairs.z_m[seen])])
            order.append((float(pairs.z_m[k]), j, int(pairs.frame[k])))
        elif at.stop > at.start:  # no view kept inside the pass: the one nearest its closest
            k = at.start + int(np.argmin(pairs.z_m[at]))
            order.append((1e6 + float(pairs.z_m[k]), j, int(pairs.frame[k])))
        else:  # counted by another rule (region): the view nearest the object
            d = enu_from_geodetic(views.position_llh, llh[j])[:, :2]
            order.append((1e9, j, int(np.argmin(np.hypot(d[:, 0], d[:, 1])))))
    out: dict[str, Any] = {}
    for n, (_, j, frame) in enumerate(sorted(order)[:max_misses]):
        view = idx["views"][int(np.argmin(np.abs(keys - frame)))]
        kf = int(view["key"])
        o = missed[j]
        where = project_miss(o.llh, o.cls, views.position_llh[kf], views.ned_from_camera[kf],
                             views.K, views.width, views.height, float(reach[j]), occ, kf)
        try:
            jpeg = ctx.blobs.get_bytes(image_key(sid, str(view["name"])))
        except KeyError:
            continue  # reaped meanwhile
        try:
            data, w, h = miss_image(jpeg, float(view["scale"]), where, o.cls,
                                    ctx.settings.evidence_jpeg_quality)
        except ValueError as exc:  # a damaged stored view: that miss goes without an image
            log.warning("evidence of %s: view %s not drawn on: %s", sid, view["name"], exc)
            continue
        name = f"miss-{n}"
        ctx.blobs.put_bytes(image_key(sid, name), data)
        out[o.object_id] = {"name": name, "t_ns": int(view["t_ns"]),
                            "range_m": round(where.range_m, 2), "width": w, "height": h,
                            "why": {"in_range": where.in_range, "in_view": where.in_view,
                                    "occluded": where.occluded}}
    return out


def change_evidence(ctx: AppContext, history: MapHistory, change_id: int) -> dict[str, Any]:
    """The document of ``GET /v1/changes/{change_id}/evidence``; raises ``change.not_found``."""
    change = history.change(change_id)
    if change is None:
        raise RequestError(404, "change.not_found", f"no change {change_id}: list the changes "
                           "at /v1/collections/changes/items")
    r = change.record
    items = (_missed_items(ctx, history, change) if r.action == "delete"
             else _sighting_items(ctx, change))
    return {"change_id": change.change_id, "object_id": r.object_id, "cls": r.cls,
            "action": r.action, "items": items}


def _url(session_id: str, name: str) -> str:
    return f"/v1/evidence/{session_id}.{name}.jpg"


def _sighting_items(ctx: AppContext, change: Change) -> list[dict[str, Any]]:
    r = change.record
    radius = ctx.pipeline_options.params.match_radius(r.cls)
    sessions = list(dict.fromkeys([*r.evidence.sessions, change.session_id]))
    out: list[dict[str, Any]] = []
    for sid in sessions:
        idx = DOCS.get(ctx, index_key(sid))
        if idx is None:
            continue
        obs = [o for o in idx["observations"] if o["cls"] == r.cls]
        if not obs:
            continue
        d = enu_from_geodetic(np.array([o["llh"] for o in obs], dtype=np.float64),
                              np.asarray(r.position, dtype=np.float64))
        dist = np.hypot(d[:, 0], d[:, 1])
        sizes = idx.get("sizes", {})
        view_t = {str(v["name"]): int(v["t_ns"]) for v in idx.get("views", [])}
        for k in np.argsort(dist):
            if dist[k] > radius:
                break
            o = obs[int(k)]
            crop, key = o["crop"], o["keyframe"]
            near = {"observation_id": o["obs_id"], "distance_m": round(float(dist[k]), 2)}
            out.append({"kind": "sighting", "session_id": sid, "t_ns": int(o["t_ns"]),
                        "range_m": o["range_m"], "confidence": o["confidence"],
                        "url": _url(sid, crop), "width": int(sizes.get(crop, (0, 0))[0]),
                        "height": int(sizes.get(crop, (0, 0))[1]), "why": None, **near})
            out.append({"kind": "keyframe", "session_id": sid,
                        "t_ns": view_t.get(key, int(o["t_ns"])),
                        "range_m": o.get("keyframe_range_m", o["range_m"]),
                        "confidence": o.get("keyframe_confidence", o["confidence"]),
                        "url": _url(sid, key), "width": int(sizes.get(key, (0, 0))[0]),
                        "height": int(sizes.get(key, (0, 0))[1]), "why": None,
                        "box": o.get("box"), **near})
    return out


def _missed_items(ctx: AppContext, history: MapHistory, change: Change) -> list[dict[str, Any]]:
    r = change.record
    stored = history.object(r.object_id)
    missed_by = sorted(stored.obj.missed_by) if stored is not None else []
    out: list[dict[str, Any]] = []
    for sid in dict.fromkeys([*missed_by, change.session_id]):
        doc = DOCS.get(ctx, misses_key(sid))
        m = None if doc is None else doc.get("misses", {}).get(r.object_id)
        if m is None:
            continue
        out.append({"kind": "missed_view", "session_id": sid, "t_ns": int(m["t_ns"]),
                    "range_m": m["range_m"], "confidence": None,
                    "url": _url(sid, str(m["name"])), "width": int(m["width"]),
                    "height": int(m["height"]), "why": m["why"]})
    return out


@dataclass(frozen=True, slots=True)
class Image:
    data: bytes
    etag: str


def evidence_image(ctx: AppContext, key: str) -> Image:
    """The JPEG of ``/v1/evidence/<key>.jpg`` and its strong ETag (sha256 of the bytes);
    raises ``evidence.not_found``."""
    m = KEY.fullmatch(key)
    if m is None:
        raise RequestError(404, "evidence.not_found", f"no evidence image {key[:80]!r}: take "
                           "the URLs from /v1/changes/{id}/evidence")
    try:
        data = ctx.blobs.get_bytes(image_key(m["sid"], m["name"]))
    except KeyError:
        raise RequestError(404, "evidence.not_found", f"no evidence image {key!r} (removed "
                           "after HDMAP_EVIDENCE_DAYS, or never made)") from None
    return Image(data, '"' + hashlib.sha256(data).hexdigest() + '"')


def reap_evidence(ctx: AppContext, now_s: float | None = None) -> int:
    """Remove the evidence of every session whose index is older than
    ``HDMAP_EVIDENCE_DAYS`` (and of sessions without an index, once their images are);
    the number of objects removed."""
    cutoff = (time.time() if now_s is None else now_s) - ctx.settings.evidence_days * 86400
    by_session: dict[str, list[tuple[str, float]]] = {}
    for key, mtime in ctx.blobs.list_keys(PREFIX):
        sid = key[len(PREFIX):].split("/", 1)[0]
        by_session.setdefault(sid, []).append((key, mtime))
    removed = 0
    for sid, keys in by_session.items():
        stamp = [t for k, t in keys if k == index_key(sid)]
        if max(stamp or [t for _, t in keys]) >= cutoff:
            continue
        for k, _ in sorted(keys, key=lambda kt: kt[0] == index_key(sid)):  # the index last
            ctx.blobs.delete(k)
            removed += 1
    return removed
