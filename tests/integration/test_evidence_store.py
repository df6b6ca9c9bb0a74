"""The evidence documents in a real service context (SQLite service database, the local blob
store): a change's evidence looks into the 12 most recently recorded sessions and one
observation each (the nearest) and says what it left out; a re-perception's images never
answer under the names a cached, older index holds; the document cache is an LRU bounded by
bytes as well as by count."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from hdmap.config import load_settings
from hdmap.errors import RequestError
from hdmap.geo.geodesy import geodetic_from_enu
from hdmap.mapping.history import Change, ChangeRecord, Evidence
from hdmap.pipeline.evidence import EvidenceSet, encode_jpeg
from hdmap.pipeline.run import PerceivedSession
from hdmap.ports import Detections
from hdmap.service import evidence as svc
from hdmap.service.context import AppContext
from hdmap.service.db import transaction
from hdmap.service.sessions import SessionStore
from tests.integration.test_blobs import s3_endpoint  # noqa: F401  (a fixture: moto's S3)

pytestmark = pytest.mark.integration

WHERE = np.array([51.05, -114.07, 1040.0])
T0 = 1_780_000_000_000_000_000


def _ctx(tmp: Path) -> AppContext:
    return AppContext(load_settings(data_dir=tmp))


def _perceived(sid: str, east_m: list[float], bgr: tuple[int, int, int]) -> PerceivedSession:
    """A perceived session whose evidence holds one post observation ``east_m`` east of
    ``WHERE`` each (crop-j, all on view-0), its images of one colour."""
    ev = EvidenceSet(sid)
    img = np.full((40, 20, 3), bgr, np.uint8)
    for j, e in enumerate(east_m):
        llh = geodetic_from_enu(np.array([e, 0.0, 0.0]), WHERE).tolist()
        ev.images[f"crop-{j}"] = encode_jpeg(img, 90)
        ev.sizes[f"crop-{j}"] = (20, 40)
        ev.observations.append({
            "obs_id": f"{sid}:{j}", "cls": "post", "llh": llh, "t_ns": T0 + j, "frame": 0,
            "range_m": 10.0 + j, "confidence": 0.9, "crop": f"crop-{j}",
            "keyframe": "view-0", "keyframe_range_m": 10.0, "keyframe_confidence": 0.9,
            "box": [1, 2, 3, 4]})
    ev.images["view-0"] = encode_jpeg(np.full((80, 160, 3), bgr, np.uint8), 90)
    ev.sizes["view-0"] = (160, 80)
    ev.views.append({"name": "view-0", "key": 0, "frame": 0, "t_ns": T0, "scale": 0.5})
    empty = Detections.empty()
    return PerceivedSession(sid, "phone", np.zeros(0, np.int64), np.zeros((0, 3)),
                            np.zeros((0, 3, 3)), empty, [], None, 320, 160, {}, {},
                            evidence=ev)


def _change(own: str, others: list[str], action: str = "add") -> Change:
    rec = ChangeRecord("add:post:1", "post", action,  # type: ignore[arg-type]
                       tuple(WHERE.tolist()), None, tuple(WHERE.tolist()),  # type: ignore[arg-type]
                       Evidence(tuple(sorted(others)), len(others) + 1))
    return Change(7, 3, own, T0, rec)


def _recorded(ctx: AppContext, sid: str, t_ns: int) -> None:
    transaction(ctx.engine, lambda c: SessionStore.insert(
        c, sid, "phone", None, f"bundles/{sid}.zip", "0" * 64, 1, f"job-{sid}"))
    ctx.sessions.set_track(sid, [[*WHERE.tolist(), t_ns]])


def _image(ctx: AppContext, url: str) -> np.ndarray:
    key = url.removeprefix("/v1/evidence/").removesuffix(".jpg")
    img = cv2.imdecode(np.frombuffer(svc.evidence_image(ctx, key).data, np.uint8),
                       cv2.IMREAD_COLOR)
    assert img is not None
    return np.asarray(img)


def test_a_change_looks_into_the_12_most_recent_sessions_one_observation_each(
        tmp_path: Path) -> None:
    ctx = _ctx(tmp_path)
    others = [f"s-{i:02d}" for i in range(15)]
    for i, sid in enumerate([*others, "own"]):
        svc.store_perceived(ctx, _perceived(sid, [1.5, 0.4, 1.0, 9.0], (0, 0, 200)))
        _recorded(ctx, sid, T0 + i * 10**9)  # s-14 recorded last of the others
    svc.DOCS._docs.clear()
    doc = svc.evidence_doc(ctx, _change("own", others), [])
    assert svc.MAX_SESSIONS == 12
    shown = list(dict.fromkeys(i["session_id"] for i in doc["items"]))
    assert shown == ["own", *[f"s-{i:02d}" for i in range(14, 3, -1)]]
    assert doc["sessions_total"] == 16 and doc["sessions_left_out"] == 4
    # 3 posts within the match radius (3 m) per session, one listed: 2 left out of each
    assert doc["observations_left_out"] == 12 * 2
    assert len(doc["items"]) == 24
    assert [i["kind"] for i in doc["items"]] == ["sighting", "keyframe"] * 12
    assert {i["distance_m"] for i in doc["items"]} == {0.4}  # the nearest of each
    assert {i["observation_id"].split(":")[1] for i in doc["items"]} == {"1"}
    # a session without a recording time yet comes after those with one
    assert ctx.sessions.most_recent(["nosuch", "s-00", "s-01"], 2) == ["s-01", "s-00"]
    assert ctx.sessions.most_recent(["nosuch", "s-00"], 2) == ["nosuch", "s-00"]


def test_a_stale_index_never_serves_a_re_perceptions_pixels(tmp_path: Path) -> None:
    """The API's cache holds a session's index; the session is perceived again (blue where
    it was red): the cached document's images answer 404, never the new pixels, and the
    new index's images are the new ones. The old generation is gone from the store."""
    ctx = _ctx(tmp_path)
    svc.DOCS._docs.clear()
    svc.store_perceived(ctx, _perceived("own", [0.5], (0, 0, 200)))
    ctx.blobs.put_bytes(svc.misses_key("own"), b"{}")  # a mapping's misses, now stale
    ctx.blobs.put_bytes(svc.image_key("own", "miss-0.1"), b"\xff\xd8\xff")
    first = svc.evidence_doc(ctx, _change("own", []), [])
    urls = [i["url"] for i in first["items"]]
    assert len(urls) == 2
    assert all(_image(ctx, u)[..., 2].mean() > 150 for u in urls)  # red
    svc.store_perceived(ctx, _perceived("own", [0.5], (200, 0, 0)))
    cached = svc.evidence_doc(ctx, _change("own", []), [])
    assert [i["url"] for i in cached["items"]] == urls  # the cache still has the old index
    for u in urls:
        with pytest.raises(RequestError) as err:
            _image(ctx, u)
        assert err.value.status == 404 and err.value.code == "evidence.not_found"
    svc.DOCS._docs.clear()
    fresh = svc.evidence_doc(ctx, _change("own", []), [])
    assert {i["url"] for i in fresh["items"]}.isdisjoint(urls)
    assert all(_image(ctx, i["url"])[..., 0].mean() > 150 for i in fresh["items"])  # blue
    idx = svc.load_index(ctx, "own")
    assert idx is not None
    names = sorted(k.rsplit("/", 1)[1] for k, _ in ctx.blobs.list_keys("evidence/own/"))
    assert names == sorted(["index.json", f"crop-0.{idx['generation']}.jpg",
                            f"view-0.{idx['generation']}.jpg"])


def test_the_document_cache_is_an_lru_bounded_by_bytes(tmp_path: Path) -> None:
    ctx = _ctx(tmp_path)
    for sid in ("a", "b", "c"):
        svc.store_perceived(ctx, _perceived(sid, [0.5] * 20, (0, 0, 200)))
    one = ctx.blobs.size(svc.index_key("a"))
    cache = svc.DocCache(max_bytes=int(2.5 * one))
    for sid in ("a", "b", "a"):  # a used last
        assert cache.get(ctx, svc.index_key(sid)) is not None
    assert len(cache) == 2 and cache.bytes == 2 * one
    assert cache.get(ctx, svc.index_key("c")) is not None  # b, least recently used, goes
    assert len(cache) == 2 and cache.bytes <= 2.5 * one
    for sid in ("a", "b", "c"):
        ctx.blobs.delete(svc.index_key(sid))
    assert cache.get(ctx, svc.index_key("a")) is not None  # kept
    assert cache.get(ctx, svc.index_key("c")) is not None  # kept
    assert cache.get(ctx, svc.index_key("b")) is None  # dropped: read again, gone
    small = svc.DocCache(max_bytes=one // 2)  # a document larger than the bound: not kept
    svc.store_perceived(ctx, _perceived("d", [0.5] * 20, (0, 0, 200)))
    assert small.get(ctx, svc.index_key("d")) is not None and len(small) == 0


def test_the_reaper_streams_and_deletes_in_batches_on_s3(tmp_path: Path,
                                                        s3_endpoint: str) -> None:  # noqa: F811
    """On moto's S3 server: two sessions' evidence, one of 1100 images (two DeleteObjects
    requests) and an index; fresh, both stay; past the days, every object goes."""
    import time
    import uuid

    from hdmap.store.blobs import S3BlobStore

    s3 = S3BlobStore(f"ev-{uuid.uuid4().hex[:8]}", s3_endpoint, access_key="test",
                     secret_key="test")
    s3.ensure_bucket()
    ctx = _ctx(tmp_path)
    ctx.__dict__["blobs"] = s3  # the context's blob store (a cached property): this bucket
    for j in range(1100):
        s3.put_bytes(svc.image_key("old-1", f"crop-{j}.1"), b"\xff\xd8\xff")
    s3.put_bytes(svc.index_key("old-1"), b"{}")
    svc.store_perceived(ctx, _perceived("old-2", [0.5], (0, 0, 200)))
    assert svc.reap_evidence(ctx) == 0  # fresh
    assert len(list(s3.list_keys("evidence/"))) == 1101 + 3
    later = time.time() + 91 * 86400
    assert svc.reap_evidence(ctx, now_s=later) == 1101 + 3
    assert list(s3.list_keys("evidence/")) == []
