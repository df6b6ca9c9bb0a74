"""The analysts' map as reviewed: an engine delete waits for its reviewer."""

from __future__ import annotations

from hdmap.api.routes.features import object_feature, published_status
from hdmap.mapping.history import StoredObject
from hdmap.mapping.types import MapObject


def _stored(status: str, review: str | None) -> StoredObject:
    return StoredObject(MapObject("post-1", "post", (51.0, -114.0, 1000.0), status),  # type: ignore[arg-type]
                        "survey", 3, review)


def test_a_delete_waits_for_its_reviewer() -> None:
    assert published_status(_stored("deleted", "pending")) == "active"
    assert published_status(_stored("deleted", "rejected")) == "active"
    assert published_status(_stored("deleted", "accepted")) == "deleted"
    assert published_status(_stored("deleted", None)) == "deleted"
    assert published_status(_stored("active", "pending")) == "active"
    props = object_feature(_stored("deleted", "pending"))["properties"]
    assert props["status"] == "active" and props["engine_status"] == "deleted"
