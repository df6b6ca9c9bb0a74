"""The analysts' map as reviewed (the state machine of docs/api.md "Review"): an engine
delete waits for its reviewer, a rejected delete is back, a rejected add is gone."""

from __future__ import annotations

from hdmap.api.routes.features import object_feature, published_status
from hdmap.mapping.history import StoredObject
from hdmap.mapping.review import engine_status_after, in_effect
from hdmap.mapping.types import MapObject


def _stored(status: str, review: str | None, action: str | None = "delete") -> StoredObject:
    return StoredObject(MapObject("post-1", "post", (51.0, -114.0, 1000.0), status),  # type: ignore[arg-type]
                        "survey", 3, review, review_action=action)


def test_a_delete_waits_for_its_reviewer_and_a_rejected_one_is_undone() -> None:
    assert published_status(_stored("deleted", "pending")) == "active"
    assert published_status(_stored("deleted", "rejected")) == "active"
    assert published_status(_stored("active", "rejected")) == "active"
    assert published_status(_stored("deleted", "accepted")) == "deleted"
    assert published_status(_stored("deleted", None)) == "deleted"
    assert published_status(_stored("active", "pending")) == "active"
    props = object_feature(_stored("deleted", "pending"))["properties"]
    assert props["status"] == "active" and props["engine_status"] == "deleted"


def test_a_rejected_add_is_not_on_the_map_an_accepted_one_is() -> None:
    assert published_status(_stored("active", "rejected", "add")) is None
    assert published_status(_stored("deleted", "rejected", "add")) is None
    assert published_status(_stored("active", "accepted", "add")) == "active"
    assert published_status(_stored("active", "pending", "add")) == "active"
    assert published_status(_stored("active", "rejected", "move")) == "active"


def test_what_a_decision_does_to_the_stored_object_and_to_its_change() -> None:
    assert engine_status_after("delete", "pending", "rejected") == "active"
    assert engine_status_after("add", "pending", "rejected") == "deleted"
    assert engine_status_after("delete", "rejected", "pending") == "deleted"
    assert engine_status_after("add", "rejected", "pending") == "active"
    assert engine_status_after("delete", "pending", "accepted") is None
    assert engine_status_after("delete", "accepted", "pending") is None
    assert engine_status_after("move", "pending", "rejected") is None
    assert not in_effect("delete", "rejected") and not in_effect("add", "rejected")
    assert in_effect("move", "rejected") and in_effect("delete", "pending")
    assert in_effect("add", "accepted") and in_effect("add", "auto_applied")
