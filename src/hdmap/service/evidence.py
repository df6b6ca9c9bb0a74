"""Evidence images in the blob store, beside the perception output (issue 28).

Per session, under ``evidence/<session>/``:

* ``<name>.<generation>.jpg``: the images :func:`hdmap.pipeline.evidence.collect_evidence`
  made while perceiving (``crop-N``: an observation's crop; ``view-N``: keyframe N downscaled,
  an observation's keyframe or a view the misses are drawn on) and the missed views the
  mapping stage drew (``miss-N``). ``generation``: when the set was written (hex ns), so that
  an image name is never reused for other pixels: a re-perception (or a re-mapping, for the
  misses) writes a new generation and then deletes the old one, and a reader holding an old
  document (:class:`DocCache`) gets 404 for its images, never another image;
* ``index.json``: the observations (id, class, llh, ``t_ns``, ``range_m``, confidence, crop
  and keyframe names), the views (keyframe position, time, scale) and each image's size;
* ``misses.json``: per object the session counted a miss of, the view drawn and why the pass
  counted (in range, in view, not occluded).

:func:`change_evidence` answers ``GET /v1/changes/{id}/evidence``: for an add, keep or move,
in each of the :data:`MAX_SESSIONS` most recently recorded sessions behind it, the nearest
observation of the same class within the class's match radius of the change's position (a
crop and a keyframe); for a delete, the missed views of the :data:`MAX_SESSIONS` most recent
sessions that missed the object; how many sessions and observations were left out is said.
:func:`reap_evidence` removes a session's evidence once its index is older than
``HDMAP_EVIDENCE_DAYS``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
import time
from dataclasses import dataclass
from itertools import groupby
from typing import Any

import numpy as np

from hdmap.errors import RequestError
from hdmap.geo.geodesy import enu_from_geodetic
from hdmap.geo.visibility import in_view
from hdmap.mapping.history import Change
from hdmap.mapping.types import MapObject, Params, ViewTrack
from hdmap.mapping.visible import occluders, reach
from hdmap.pipeline.evidence import EvidenceOptions, EvidenceSet, miss_image, project_miss
from hdmap.pipeline.run import PerceivedSession, SessionResult
from hdmap.ports import MapHistory, Region
from hdmap.service.context import AppContext
from hdmap.service.evidence_docs import DOCS, FORMAT, PREFIX, index_key, load_index
from hdmap.service.evidence_docs import DocCache as DocCache  # re-exported (tests)
from hdmap.service.ingest import SESSION_ID

log = logging.getLogger("hdmap.evidence")

#: an image's key in its URL: ``<session>.<name>`` (``/v1/evidence/<key>.jpg``), the name
#: ``crop-N.<generation>``, ``view-N.<generation>`` or ``miss-N.<generation>`` (without the
#: generation: a set stored before names carried it, still served until it is reaped)
KEY = re.compile(rf"^(?P<sid>{SESSION_ID.pattern.strip('^$')})\.(?P<name>(crop|view|miss)"
                 r"-[0-9]{1,7}(\.[0-9a-f]{1,16})?)$")
#: a change's evidence looks into at most this many sessions (the most recently recorded)
MAX_SESSIONS = 12


def image_key(session_id: str, name: str) -> str:
    return f"{PREFIX}{session_id}/{name}.jpg"


def misses_key(session_id: str) -> str:
    return f"{PREFIX}{session_id}/misses.json"


def store_perceived(ctx: AppContext, p: PerceivedSession) -> int:
    """Store the evidence images and index of a perceived session (none when evidence is
    off), as a new generation, then delete what an earlier perception of the session left
    (its images, misses and missed views); the bytes stored."""
    ev = p.evidence
    if ev is None:
        return 0
    created_ns = time.time_ns()
    gen = f"{created_ns:x}"
    total = 0
    written = {index_key(p.session_id)}
    for name, data in ev.images.items():
        written.add(image_key(p.session_id, f"{name}.{gen}"))
        ctx.blobs.put_bytes(image_key(p.session_id, f"{name}.{gen}"), data)
        total += len(data)
    doc = index_doc(ev, p, created_ns)
    data = json.dumps(doc).encode()
    ctx.blobs.put_bytes(index_key(p.session_id), data)  # last: a reader finds complete sets
    _delete_others(ctx, p.session_id, written, "")
    return total + len(data)


def index_doc(ev: EvidenceSet, p: PerceivedSession, created_ns: int) -> dict[str, Any]:
    """The index of ``ev``, its image names carrying the generation (``created_ns``)."""
    gen = f"{created_ns:x}"
    obs = [{**o, "crop": f"{o['crop']}.{gen}", "keyframe": f"{o['keyframe']}.{gen}"}
           for o in ev.observations]
    views = [{**v, "name": f"{v['name']}.{gen}"} for v in ev.views]
    return {"format": FORMAT, "session_id": ev.session_id, "created_ns": created_ns,
            "generation": gen, "width": p.width, "height": p.height, "observations": obs,
            "views": views, "sizes": {f"{k}.{gen}": list(v) for k, v in ev.sizes.items()},
            "budget": ev.budget}


def _delete_others(ctx: AppContext, session_id: str, keep: set[str], name_prefix: str) -> int:
    """Delete the session's evidence objects whose name starts with ``name_prefix`` and
    that are not in ``keep`` (an earlier generation); the number deleted."""
    start = f"{PREFIX}{session_id}/{name_prefix}"
    old = [k for k, _ in ctx.blobs.list_keys(start) if k not in keep]
    return ctx.blobs.delete_many(old) if old else 0


def store_misses(ctx: AppContext, result: SessionResult, region: Region,
                 params: Params) -> int:
    """After the mapping stage: for each object this session counted a miss of (its id in
    the object's ``missed_by``), at most ``EvidenceOptions.max_misses`` (the nearest passes
    first), draw where it should have been on the view nearest the pass's closest keyframe
    and store it with why the pass counted, as a new generation; then delete the missed
    views an earlier mapping of the session drew. The number drawn."""
    sid = result.session_id
    idx = load_index(ctx, sid)
    views = result.views
    if idx is None or views is None or not idx.get("views"):
        return 0
    missed = [o for o in ctx.map_store.objects_in(region) if sid in o.missed_by]
    opts = ctx.pipeline_options.evidence or EvidenceOptions()
    gen = f"{time.time_ns():x}"
    drawn = draw_misses(ctx, idx, missed, views, params, opts.max_misses, gen) \
        if missed else {}
    ctx.blobs.put_bytes(misses_key(sid), json.dumps(
        {"format": FORMAT, "session_id": sid, "misses": drawn}).encode())
    _delete_others(ctx, sid, {image_key(sid, str(m["name"])) for m in drawn.values()},
                   "miss-")
    return len(drawn)


def draw_misses(ctx: AppContext, idx: dict[str, Any], missed: list[MapObject],
                views: ViewTrack, params: Params, max_misses: int,
                gen: str) -> dict[str, Any]:
    sid = str(idx["session_id"])
    llh = np.array([o.llh for o in missed], dtype=np.float64)
    reach_m = reach(missed, views, params)
    occ = occluders(views)
    pairs = in_view(llh, views.position_llh, views.ned_from_camera, views.K, views.width,
                    views.height, max_depth_m=reach_m, occluders=occ)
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
                             views.K, views.width, views.height, float(reach_m[j]), occ,
                             kf)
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
        name = f"miss-{n}.{gen}"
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
    stored = history.object(r.object_id) if r.action == "delete" else None
    return evidence_doc(ctx, change, sorted(stored.obj.missed_by) if stored is not None else [])


def evidence_doc(ctx: AppContext, change: Change, missed_by: list[str]) -> dict[str, Any]:
    """The evidence of ``change``; ``missed_by``: for a delete, the sessions that missed
    its object (the stored object's ``missed_by``)."""
    r = change.record
    behind = missed_by if r.action == "delete" else list(r.evidence.sessions)
    candidates = list(dict.fromkeys([*behind, change.session_id]))
    sessions = recent_sessions(ctx, change.session_id, candidates)
    items, nearby_left_out = (_missed_items(ctx, change, sessions) if r.action == "delete"
                              else _sighting_items(ctx, change, sessions))
    return {"change_id": change.change_id, "object_id": r.object_id, "cls": r.cls,
            "action": r.action, "items": items, "sessions_total": len(candidates),
            "sessions_left_out": len(candidates) - len(sessions),
            "observations_left_out": nearby_left_out}


def recent_sessions(ctx: AppContext, own: str, candidates: list[str]) -> list[str]:
    """The sessions a change's evidence looks into: its own session and the most recently
    recorded others, :data:`MAX_SESSIONS` in all."""
    others = [s for s in candidates if s != own]
    return [own, *ctx.sessions.most_recent(others, MAX_SESSIONS - 1)]


def _url(session_id: str, name: str) -> str:
    return f"/v1/evidence/{session_id}.{name}.jpg"


def _sighting_items(ctx: AppContext, change: Change,
                    sessions: list[str]) -> tuple[list[dict[str, Any]], int]:
    """Per session, its observation of the change's class nearest the change (within the
    class's match radius): a sighting (the crop) and its keyframe; and how many other
    observations that near were left out."""
    r = change.record
    radius = ctx.pipeline_options.params.match_radius(r.cls)
    out: list[dict[str, Any]] = []
    left_out = 0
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
        near = int((dist <= radius).sum())
        if not near:
            continue
        left_out += near - 1
        sizes = idx.get("sizes", {})
        view_t = {str(v["name"]): int(v["t_ns"]) for v in idx.get("views", [])}
        for k in np.argsort(dist)[:1]:  # the nearest
            o = obs[int(k)]
            crop, key = o["crop"], o["keyframe"]
            which = {"observation_id": o["obs_id"], "distance_m": round(float(dist[k]), 2)}
            out.append({"kind": "sighting", "session_id": sid, "t_ns": int(o["t_ns"]),
                        "range_m": o["range_m"], "confidence": o["confidence"],
                        "url": _url(sid, crop), "width": int(sizes.get(crop, (0, 0))[0]),
                        "height": int(sizes.get(crop, (0, 0))[1]), "why": None, **which})
            out.append({"kind": "keyframe", "session_id": sid,
                        "t_ns": view_t.get(key, int(o["t_ns"])),
                        "range_m": o.get("keyframe_range_m", o["range_m"]),
                        "confidence": o.get("keyframe_confidence", o["confidence"]),
                        "url": _url(sid, key), "width": int(sizes.get(key, (0, 0))[0]),
                        "height": int(sizes.get(key, (0, 0))[1]), "why": None,
                        "box": o.get("box"), **which})
    return out, left_out


def _missed_items(ctx: AppContext, change: Change,
                  sessions: list[str]) -> tuple[list[dict[str, Any]], int]:
    """Per session that missed the object, its missed view (and 0 left out: one each)."""
    r = change.record
    out: list[dict[str, Any]] = []
    for sid in sessions:
        doc = DOCS.get(ctx, misses_key(sid))
        m = None if doc is None else doc.get("misses", {}).get(r.object_id)
        if m is None:
            continue
        out.append({"kind": "missed_view", "session_id": sid, "t_ns": int(m["t_ns"]),
                    "range_m": m["range_m"], "confidence": None,
                    "url": _url(sid, str(m["name"])), "width": int(m["width"]),
                    "height": int(m["height"]), "why": m["why"]})
    return out, 0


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
    the number of objects removed. The listing is streamed (a store lists in key order, so
    one session's keys come together): one session's keys in memory at a time, deleted in
    batches (:meth:`hdmap.store.blobs.BlobStore.delete_many`), its index last."""
    cutoff = (time.time() if now_s is None else now_s) - ctx.settings.evidence_days * 86400
    removed = 0
    listing = ctx.blobs.list_keys(PREFIX)
    for sid, group in groupby(listing, key=lambda kt: kt[0][len(PREFIX):].split("/", 1)[0]):
        keys = list(group)
        index = index_key(sid)
        stamp = [t for k, t in keys if k == index]
        if max(stamp or [t for _, t in keys]) >= cutoff:
            continue
        removed += ctx.blobs.delete_many([k for k, _ in keys if k != index])
        if stamp:  # last: a session with its index is complete or being removed
            ctx.blobs.delete(index)
            removed += 1
    return removed
