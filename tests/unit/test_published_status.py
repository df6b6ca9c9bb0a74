"""The analysts' map as reviewed (the state machine of docs/api.md "Review"): an engine
delete waits for its reviewer, a rejected delete is back, a rejected add is gone."""

from __future__ import annotations

from hdmap.api.geojson import object_feature, published_status
from hdmap.mapping.history import Change, ChangeRecord, Evidence, StoredObject, net_diff
from hdmap.mapping.review import engine_status_after, in_effect, published_changes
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


def _change(cid: int, rev: int, action: str, state: str, before: bool, after: bool) -> Change:
    at = (51.0, -114.0, 1000.0)
    rec = ChangeRecord("post-1", "post", action, at, at if before else None,  # type: ignore[arg-type]
                       at if after else None, Evidence())
    return Change(cid, rev, f"s{rev}", rev, rec, state)


def test_the_diff_nets_the_changes_as_the_published_map_saw_them() -> None:
    keep = _change(1, 1, "keep", "auto_applied", True, True)
    deleted = _change(2, 2, "delete", "rejected", True, False)
    later = _change(3, 3, "update", "auto_applied", False, False)  # the engine kept it deleted
    assert net_diff(published_changes([keep, deleted, later])) == []
    assert [e.action for e in net_diff([keep, deleted, later])] == ["delete"]
    added = _change(1, 1, "add", "rejected", False, True)
    seen = _change(2, 2, "keep", "auto_applied", True, True)
    gone = _change(3, 3, "update", "auto_applied", False, False)
    assert published_changes([added, seen, gone]) == []
    again = _change(4, 4, "add", "pending", False, True)
    assert [e.action for e in net_diff(published_changes([added, seen, gone, again]))] == [
        "create"]
