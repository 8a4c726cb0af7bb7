"""The one ref table: names that could be read as something else are refused; ids resolve to
themselves; a ref that holds anything but an id is damaged, never followed."""

import numpy as np
import pytest

from irpo_data.base.errors import (
    Corrupted,
    InvalidData,
    NameExists,
    NotFound,
    PolicyNotFound,
    VersionNotFound,
)
from irpo_data.ops.boost import boost
from tests.factories import reach_version, store_files


@pytest.fixture
def two(store):
    a = reach_version(store, [(1, 4), (2, 3)])
    b = reach_version(store, [(2, 2), (5, 3)], seed=10)
    return store, a, b


@pytest.mark.parametrize("name, message", [
    ("cafe", "id prefix"), ("DEADBEEF", "id prefix"), ("0123abcd", "id prefix"),
    ("main", "reserved"), ("TEMP", "reserved"), ("information_schema", "reserved"),
    ("pg_catalog", "reserved"), ("system", "reserved"), ("memory", "reserved"),
    ("policies", "reserved"), ("v9", "given automatically"), ("V3", "given automatically"),
    ("ok\n", "invalid name"), ("ok\x00", "invalid name"), ("tab\tname", "invalid name"),
    ("../x", "invalid name"), ("", "invalid name"), ("x" * 65, "invalid name"),
])
def test_names_that_read_as_something_else_are_refused(two, name, message):
    store, a, _ = two
    before = store_files(store)
    with pytest.raises(InvalidData, match=message):
        store.tag(a.id, name)
    with pytest.raises(InvalidData, match=message):
        reach_version(store, [(7, 3)], name=name)
    assert store_files(store) == before


def test_a_name_differing_only_in_case_is_refused(two):
    store, a, b = two
    store.tag(a, "best")
    with pytest.raises(NameExists, match="differs only in case from the name 'best'"):
        store.tag(b, "Best")
    with pytest.raises(NameExists, match="already names version"):
        store.tag(b, "best")
    assert store.resolve("best") == a.id


def test_a_full_id_always_names_itself(two):
    store, a, b = two
    # a ref named like b's id, made by hand (tag refuses it), pointing at a
    (store.root / "refs" / b.id).write_text(a.id)
    assert store.resolve(b.id) == b.id
    assert store.get(b.id).to_numpy(["action"])["action"].shape == (5, 4)
    assert store.resolve(a.id[:8]) == a.id


@pytest.mark.parametrize("content, why", [
    ("../../x", "does not hold a version id"),
    ("0" * 64, "which is not in the store"),
    ("", "does not hold a version id"),
    ("{id}\n", "does not hold a version id"),
])
def test_a_ref_holding_anything_but_an_id_is_damaged(two, content, why):
    store, a, _ = two
    (store.root / "refs" / "bad").write_text(content.format(id=a.id))
    with pytest.raises(Corrupted, match=f"'bad' is damaged.*{why}"):
        store.get("bad")
    assert "bad" not in store.refs()
    assert any(p.startswith("refs/bad: ") for p in store.verify().problems)
    assert store.get("v1").id == a.id  # the others are untouched


def test_a_symlinked_ref_is_damaged_and_not_followed(two, tmp_path):
    store, a, _ = two
    outside = tmp_path / "elsewhere"
    outside.write_text(a.id)
    (store.root / "refs" / "link").symlink_to(outside)
    with pytest.raises(Corrupted, match="symlink"):
        store.get("link")


def test_policy_refs_are_checked_the_same_way(store, tmp_path):
    (store.root / "refs" / "policies" / "pi1_0").write_text("../../../etc")
    with pytest.raises(Corrupted, match="does not hold a policy id"):
        store.policies.get("pi1_0")
    with pytest.raises(PolicyNotFound):
        store.policies.get("nothing")
    with pytest.raises(NotFound):
        store.policies.get("0" * 64)


def test_the_next_automatic_name_does_not_jump(store):
    reach_version(store, [(1, 4)])
    with pytest.raises(InvalidData):
        reach_version(store, [(2, 4)], name="v9")
    assert reach_version(store, [(3, 4)]).name == "v2"
    assert reach_version(store, [(4, 4)], name="mine").names == ["mine"]
    assert reach_version(store, [(5, 4)]).name == "v3"


def test_committing_the_same_content_adds_no_name_unless_asked(two):
    store, a, b = two
    first = boost(store, "v1", "v2")
    assert not first.reused and first.names == ["v3"]
    before = store_files(store)
    again = boost(store, "v1", "v2")
    assert again.id == first.id and again.reused and again.names == ["v3"]
    assert store_files(store) == before
    named = boost(store, "v1", "v2", name="boosted")
    assert named.reused and named.names == ["v3", "boosted"]
    reimport = reach_version(store, [(1, 4), (2, 3)])
    assert reimport.id == a.id and reimport.reused and reimport.names == ["v1"]
    assert sorted(store.refs()) == ["boosted", "v1", "v2", "v3"]


def test_untag_removes_a_tag_but_never_a_v_name_or_the_last_name(two):
    store, a, _ = two
    store.tag(a, "best")
    assert store.untag("best") == ("version", a.id)
    with pytest.raises(VersionNotFound):
        store.get("best")
    with pytest.raises(InvalidData, match="automatic name"):
        store.untag("v1")
    only = reach_version(store, [(9, 3)], name="only")
    with pytest.raises(InvalidData, match="last name"):
        store.untag("only")
    assert store.get("only").id == only.id


def test_versions_are_accepted_wherever_a_name_is(two):
    store, a, b = two
    v = store.boost(a, b)
    assert v.parents == [a.id, b.id]
    assert store.diff(a, v)["episodes_b"] == len(v)
    assert store.stats(b)["episodes"] == 2
    assert store.log(v)[0]["id"] == v.id
    assert store.tag(v, "merged").id == v.id


def test_version_iter_episodes_gives_back_what_came_in(store):
    from tests.factories import goal_episode, reach_cell_goal

    eps = [goal_episode(reach_cell_goal(k), n, seed=k) for k, n in ((1, 3), (4, 5))]
    v = store.ingest(eps, task="reach", op="test")
    back = list(v.iter_episodes())
    assert len(back) == 2
    for got, want in zip(back, eps, strict=True):
        for key in want.obs:
            np.testing.assert_array_equal(got.obs[key], want.obs[key])
        np.testing.assert_array_equal(got.action, want.action)
        np.testing.assert_array_equal(got.reward, want.reward)
        np.testing.assert_array_equal(got.terminated, want.terminated)
    final = v.final_obs()
    np.testing.assert_array_equal(final["observation"][1], eps[1].obs["observation"][-1])
    assert v.card is not None and v.card.name == "reach"
