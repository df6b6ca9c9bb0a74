"""The review queue's map: the store tests' scene (tests/integration/history_scene: 40
surveyed posts, eight sessions; post-03 and post-17 gone, post-20 moved 2.5 m, a cone seen by
five sessions) driven on 12 May 2026, one drive an hour from 09:00 UTC, plus two new objects
seen by two sessions each (``PARAMS``: an add at the second session, too few for the
policy to apply it): a hydrant (sessions 5 and 6)
and a barrier (sessions 6 and 7). Applied through the store, the sessions as rows of the
service's sessions table with their trajectories, so the drives' times are real times.

Pending after it: the move of post-20 (made by session 0), the add of the cone (session 1),
the deletes of post-03 and post-17 (session 3), the adds of the hydrant (session 6) and the
barrier (session 7).

The hydrant's two sessions also have evidence images in the blob store, in the layout the
evidence service reads (``evidence/<session>/index.json`` in format ``hdmap.evidence/1``, a
crop and a keyframe JPEG per sighting, named with the index's generation; docs/api.md
"Evidence"), so that once the evidence
route is served, ``GET /v1/changes/{id}/evidence`` of the hydrant's add lists them
(``EVIDENCE_SIZES``)."""

from __future__ import annotations

import dataclasses
import io
import json
from datetime import UTC, datetime

from PIL import Image
from sqlalchemy import insert

from hdmap.mapping.types import Observation, SessionEvidence
from hdmap.service.context import AppContext
from hdmap.store.schema import SessionRow
from tests.integration import history_scene, scene

T0_NS = int(datetime(2026, 5, 12, 9, 0, tzinfo=UTC).timestamp()) * 10**9
HOUR_NS = 3600 * 10**9
SPEED_NS_PER_M = 10**8  # 10 m/s
# an add at the second session's sighting (the default waits for a third, which the policy
# then applies at once): so adds wait for a reviewer too
PARAMS = dataclasses.replace(history_scene.PARAMS, adding_threshold=1)
NEW = {"hydrant": ((255.0, 0.5), (5, 6)), "barrier": ((335.0, 0.0), (6, 7))}


EVIDENCE_SIZES = {"crop-0": (64, 96), "view-0": (256, 144)}  # (width, height), px


def drive_start_ns(s: int) -> int:
    return T0_NS + s * HOUR_NS


def _seen_at(s: int, east_m: float) -> int:
    return drive_start_ns(s) + int((east_m + 20.0) * SPEED_NS_PER_M)


def sessions() -> list[SessionEvidence]:
    out = []
    for s, ev in enumerate(history_scene.sessions()):
        obs = [dataclasses.replace(o, t_ns=_seen_at(s, 10.0 * (k % 40)))
               for k, o in enumerate(ev.observations)]
        for cls, ((e, n), who) in NEW.items():
            if s in who:
                obs.append(Observation(f"{ev.session_id}:{cls}:0", ev.session_id,
                                       f"dev{s % 3}", _seen_at(s, e), cls,
                                       scene.llh(e + 0.1 * s, n), n_frames=4))
        out.append(dataclasses.replace(ev, t_ns=drive_start_ns(s), observations=tuple(obs)))
    return out


def _jpeg(size: tuple[int, int], shade: int) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", size, (shade, 90, 255 - shade)).save(buf, format="JPEG", quality=60)
    return buf.getvalue()


KEYFRAME_BOX = (40, 30, 100, 90)  # the sighting's box in the keyframe's pixels


def _store_evidence(ctx: AppContext, evs: list[SessionEvidence]) -> None:
    """The hydrant's sightings' crops and keyframes, and each session's index."""
    for s, ev in enumerate(evs):
        obs = [o for o in ev.observations if o.cls == "hydrant"]
        if not obs:
            continue
        gen = f"{drive_start_ns(s):x}"  # the generation: image names carry it
        for name, size in EVIDENCE_SIZES.items():
            ctx.blobs.put_bytes(f"evidence/{ev.session_id}/{name}.{gen}.jpg",
                                _jpeg(size, 40 * s))
        index = {"format": "hdmap.evidence/1", "session_id": ev.session_id,
                 "created_ns": drive_start_ns(s), "generation": gen, "width": 1920,
                 "height": 1080,
                 "observations": [{"obs_id": o.obs_id, "cls": o.cls, "llh": list(o.llh),
                                   "t_ns": o.t_ns, "frame": 0, "range_m": 12.5,
                                   "confidence": 0.9, "crop": f"crop-0.{gen}",
                                   "keyframe": f"view-0.{gen}", "box": list(KEYFRAME_BOX)}
                                  for o in obs],
                 "views": [{"name": f"view-0.{gen}", "key": 0, "frame": 0, "t_ns": obs[0].t_ns,
                            "scale": 256 / 1920}],
                 "sizes": {f"{k}.{gen}": list(v) for k, v in EVIDENCE_SIZES.items()}}
        ctx.blobs.put_bytes(f"evidence/{ev.session_id}/index.json", json.dumps(index).encode())


def setup(ctx: AppContext) -> None:
    store = ctx.map_store
    store.import_objects(scene.survey())
    now = datetime.now().astimezone()
    evs = sessions()
    for ev in evs:
        store.apply(ev, scene.region(), PARAMS)
    with ctx.engine.begin() as c:
        for s, ev in enumerate(evs):
            t0 = drive_start_ns(s)
            track = [[p[1], p[0], p[2], t0 + (e + 20) * SPEED_NS_PER_M]
                     for e in range(-20, 420, 20) for p in [scene.llh(e, 1.5 * (s % 3) - 1.5)]]
            c.execute(insert(SessionRow.__table__).values(
                session_id=ev.session_id, device_id=f"dev{s % 3}",
                bundle_key=f"bundles/{ev.session_id}.zip", sha256="0" * 64, bytes=1,
                job_id=None, t_start_ns=track[0][3], t_end_ns=track[-1][3], trajectory=track,
                created_at=now))
    _store_evidence(ctx, evs)
