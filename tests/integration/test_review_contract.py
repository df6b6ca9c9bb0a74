"""Review of map changes (hdmap.ports.MapReview), the same contract on every backend: the
auto-apply policy, proposals by state, decisions with a version check (two reviewers with
the same version: one wins, the other is stale), every decision recorded."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import pytest

from hdmap.errors import RequestError, ReviewError
from hdmap.mapping.history import ChangeFilter, ObjectFilter
from hdmap.mapping.review import Proposal
from hdmap.ports import MapHistory, MapReview
from hdmap.store.open import MapRepository
from tests.integration import history_scene, scene


@pytest.fixture
def reviewed(store: MapRepository) -> MapRepository:
    assert isinstance(store, MapReview) and isinstance(store, MapHistory)
    store.import_objects(scene.survey())
    for ev in history_scene.sessions():
        store.apply(ev, scene.region(), history_scene.PARAMS)
    return store


def test_the_policy_applies_well_seen_adds_and_holds_deletes_and_moves(
        reviewed: MapRepository) -> None:
    assert isinstance(reviewed, MapReview) and isinstance(reviewed, MapHistory)
    every, n = reviewed.proposals()
    assert n == 4 and [p.proposal_id for p in every] == sorted(p.proposal_id for p in every)
    kinds = {p.object_id: (p.kind, p.status, p.version) for p in every}
    cone = next(k for k in kinds if k.startswith("add:"))
    assert kinds[cone] == ("add", "auto_applied", 1)  # seen by 3 sessions when added
    assert kinds[history_scene.MOVED] == ("move", "pending", 1)
    assert {k for k, v in kinds.items() if v[:2] == ("delete", "pending")} == scene.REMOVED
    pending, n_pending = reviewed.proposals(frozenset({"pending"}))
    assert n_pending == 3 and reviewed.proposals(frozenset({"pending"}), limit=2,
                                                 offset=2)[0] == pending[2:]
    (auto,) = [p for p in every if p.status == "auto_applied"]
    (d,) = reviewed.decisions(auto.proposal_id)
    assert (d.action, d.from_status, d.to_status, d.reviewer) == (
        "auto_apply", None, "auto_applied", "policy")
    assert reviewed.decisions(pending[0].proposal_id) == []
    # the changes carry their proposal and its state
    changes, _ = reviewed.changes(ChangeFilter())
    by_change = {p.change_id: p for p in every}
    assert {c.change_id: (c.proposal_id, c.review_state) for c in changes} == {
        k: (p.proposal_id, p.status) for k, p in by_change.items()}
    held, n_held = reviewed.changes(ChangeFilter(review_states=frozenset({"pending"})))
    assert n_held == 3 and {c.record.action for c in held} == {"delete", "move"}
    # an object is pending while one of its changes is
    objs = {s.obj.object_id: s.review_state for s in reviewed.objects(ObjectFilter())[0]}
    assert {k for k, v in objs.items() if v == "pending"} == scene.REMOVED | {
        history_scene.MOVED}
    assert objs[cone] is None


def test_decisions_check_the_version_and_are_all_recorded(reviewed: MapRepository) -> None:
    assert isinstance(reviewed, MapReview) and isinstance(reviewed, MapHistory)
    p = reviewed.proposals(frozenset({"pending"}))[0][0]
    ok = reviewed.decide(p.proposal_id, "accept", "key-a", "gone: checked on site", 1)
    assert (ok.status, ok.version, ok.comment) == ("accepted", 2, "gone: checked on site")
    assert ok.decided_ns is not None and reviewer_got(reviewed, p.proposal_id) == ["key-a"]
    with pytest.raises(ReviewError) as e:
        reviewed.decide(p.proposal_id, "reject", "key-b", "no", 1)  # saw version 1
    assert e.value.code == "review.stale" and not isinstance(e.value, RequestError)
    with pytest.raises(ReviewError) as e:
        reviewed.decide(p.proposal_id, "accept", "key-b", "again", 2)
    assert e.value.code == "review.bad_transition"
    back = reviewed.decide(p.proposal_id, "reopen", "key-b", "look again", 2)
    assert (back.status, back.version) == ("pending", 3)
    no = reviewed.decide(p.proposal_id, "reject", "key-c", "still there", 3)
    assert no.status == "rejected"
    hist = reviewed.decisions(p.proposal_id)
    assert [(d.action, d.from_status, d.to_status, d.reviewer) for d in hist] == [
        ("accept", "pending", "accepted", "key-a"), ("reopen", "accepted", "pending", "key-b"),
        ("reject", "pending", "rejected", "key-c")]
    assert [d.comment for d in hist] == ["gone: checked on site", "look again", "still there"]
    (ch,) = reviewed.changes(ChangeFilter(review_states=frozenset({"rejected"})))[0]
    assert ch.proposal_id == p.proposal_id and ch.change_id == p.change_id
    with pytest.raises(ReviewError) as e:
        reviewed.decide(10**6, "accept", "k", "", 1)
    assert e.value.code == "review.not_found"
    with pytest.raises(ReviewError) as e:
        reviewed.decide(p.proposal_id, "explode", "k", "", 4)
    assert e.value.code == "review.bad_action"


def reviewer_got(store: MapReview, proposal_id: int) -> list[str]:
    return [d.reviewer for d in store.decisions(proposal_id)]


def test_two_reviewers_with_the_same_version_one_wins(reviewed: MapRepository) -> None:
    assert isinstance(reviewed, MapReview)
    for p in reviewed.proposals(frozenset({"pending"}))[0]:
        start = threading.Barrier(2)

        def decide(who: str, action: str, pid: int = p.proposal_id,
                   start: threading.Barrier = start) -> str:
            start.wait()
            try:
                return reviewed.decide(pid, action, who, "", 1).status
            except ReviewError as exc:
                return exc.code

        with ThreadPoolExecutor(2) as pool:
            got = sorted(pool.map(decide, ["a", "b"], ["accept", "reject"]))
        assert got in (["accepted", "review.stale"], ["rejected", "review.stale"]), got
        assert len(reviewed.decisions(p.proposal_id)) == 1
        final = reviewed.proposal(p.proposal_id)
        assert final is not None and final.version == 2


def test_a_dry_run_leaves_no_history_and_no_proposals(store: MapRepository) -> None:
    assert isinstance(store, MapReview) and isinstance(store, MapHistory)
    store.import_objects(scene.survey())
    evs = history_scene.sessions()
    for ev in evs[:3]:
        store.apply(ev, scene.region(), history_scene.PARAMS)
    before = (store.revisions(), store.changes(ChangeFilter())[1], store.proposals())
    diff = store.apply(evs[3], scene.region(), history_scene.PARAMS,
                       dry_run=True)
    assert diff.deletes  # the fourth session would delete the two removed posts
    assert (store.revisions(), store.changes(ChangeFilter())[1], store.proposals()) == before


def _proposal_of(store: MapReview, object_id: str, kind: str) -> list[Proposal]:
    return [p for p in store.proposals()[0] if p.object_id == object_id and p.kind == kind]


def test_a_decision_sticks_on_the_object_and_the_next_replay_learns_it(
        reviewed: MapRepository) -> None:
    """Every backend: a rejected delete puts the object back and is not proposed again from
    the same misses (new misses still can, past a higher bar); an accepted delete stands; a
    rejected add takes the object off the map and the same sessions do not add it again."""
    assert isinstance(reviewed, MapReview) and isinstance(reviewed, MapHistory)
    kept, gone = sorted(scene.REMOVED)
    (d_kept,) = _proposal_of(reviewed, kept, "delete")
    (d_gone,) = _proposal_of(reviewed, gone, "delete")
    (add,) = [p for p in reviewed.proposals()[0] if p.kind == "add"]
    no = reviewed.decide(d_kept.proposal_id, "reject", "key-a", "still there", 1)
    assert (no.status, no.decided_by) == ("rejected", "key-a") and no.decided_ns
    yes = reviewed.decide(d_gone.proposal_id, "accept", "key-b", "gone", 1)
    assert (yes.status, yes.decided_by) == ("accepted", "key-b")
    reviewed.decide(add.proposal_id, "reopen", "key-a", "look", 1)
    reviewed.decide(add.proposal_id, "reject", "key-a", "a parked car", 2)
    assert reviewer_got(reviewed, add.proposal_id) == ["policy", "key-a", "key-a"]

    def state() -> dict[str, tuple[str, str | None]]:
        return {s.obj.object_id: (s.obj.status, s.review_state)
                for s in reviewed.objects(ObjectFilter())[0]}

    now = state()
    assert now[kept] == ("active", "rejected") and now[gone] == ("deleted", "accepted")
    assert add.object_id not in now and reviewed.object(add.object_id) is None
    one = reviewed.object(kept)
    assert one is not None and (one.review_state, one.review_action) == ("rejected", "delete")
    assert reviewed.objects(ObjectFilter())[1] == len(now)
    last = reviewed.revisions()[-1].revision
    diff = {e.object_id: e.action for e in reviewed.diff(0, last)}
    assert diff.get(gone) == "delete" and kept not in diff and add.object_id not in diff
    # the ninth session misses both posts as the eight did: the same misses, no new delete
    evs = history_scene.sessions(13)
    reviewed.apply(evs[8], scene.region(), history_scene.PARAMS)
    assert _proposal_of(reviewed, kept, "delete") == [reviewed.proposal(d_kept.proposal_id)]
    after = state()
    assert after[kept] == ("active", "rejected") and after[gone] == ("deleted", "accepted")
    assert not any(k.startswith("add:") and v[0] == "active" for k, v in after.items())
    assert not [p for p in reviewed.proposals(frozenset({"pending"}))[0] if p.kind != "move"]
    # new misses: past the threshold again (four new ones), the delete is proposed again
    for ev in evs[9:]:
        reviewed.apply(ev, scene.region(), history_scene.PARAMS)
    again = _proposal_of(reviewed, kept, "delete")
    assert [p.status for p in again] == ["rejected", "pending"]
    assert state()[kept] == ("deleted", "pending")
