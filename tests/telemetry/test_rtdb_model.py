"""Pure parts of the local database: the tree's Firebase semantics and the rules language."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.database import sample_key
from sim.rtdb import tree
from sim.rtdb.rules import Rules, RulesError

pytestmark = [pytest.mark.unit, pytest.mark.telemetry]

keys = st.text(alphabet="abcdefgh0123456789-_", min_size=1, max_size=6)
leaves = st.one_of(st.booleans(), st.integers(-10**6, 10**6), st.text(max_size=5),
                   st.floats(allow_nan=False, allow_infinity=False, width=32))
values = st.recursive(leaves, lambda c: st.dictionaries(keys, c, max_size=4), max_leaves=12)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.lists(keys, max_size=3), st.one_of(st.none(), values)), max_size=8))
def test_set_then_get_returns_what_was_written_and_leaves_no_empty_objects(writes):
    root = None
    for path, value in writes:
        v = tree.normalize(value)
        root = tree.set_at(root, tuple(path), v)
        assert tree.get(root, tuple(path)) == v

    def no_empty(node):
        if isinstance(node, dict):
            assert node, "empty object stored"
            for child in node.values():
                no_empty(child)
    no_empty(root)


def test_arrays_render_back_and_padded_keys_do_not():
    stored = tree.normalize({"a": [1, 2, 3], "p": {"0000000000": 1, "0000000001": 2}, "s": {"0": 1, "5": 2}})
    assert stored["a"] == {"0": 1, "1": 2, "2": 3}
    out = tree.render(stored)
    assert out["a"] == [1, 2, 3]
    assert out["p"] == {"0000000000": 1, "0000000001": 2}
    assert out["s"] == {"0": 1, "5": 2}                     # sparse: 5 >= 2 * 2, stays an object
    assert tree.render({"0": 1, "2": 3}) == [1, None, 3]


def test_key_order_is_integers_then_strings():
    value = {k: 1 for k in ["b", "10", "9", "a", "-1", "0000000002"]}
    assert list(tree.query(value, {"orderBy": '"$key"'})) == ["-1", "0000000002", "9", "10", "a", "b"]


def test_normalize_refuses_bad_values():
    for bad in ({"a": float("nan")}, {"a.b": 1}, {"a": object()}, {"a": {".sv": "increment"}}):
        with pytest.raises(tree.TreeError):
            tree.normalize(bad)
    assert isinstance(tree.normalize({".sv": "timestamp"}), int)
    assert tree.normalize(2.0) == 2 and isinstance(tree.normalize(2.0), int)


def test_push_ids_sort_by_time_even_within_one_millisecond():
    t = 1_700_000_000_000
    ids = [tree.push_id(now_ms=t) for _ in range(50)] + [tree.push_id(now_ms=t + 1)]
    assert ids == sorted(ids) and len(set(ids)) == len(ids) and all(len(i) == 20 for i in ids)


def test_rules_cascade_and_wildcards():
    rules = Rules({"rules": {"a": {".read": "auth.uid == 'u'", "$x": {".write": "$x === auth.uid"}},
                             "open": {".read": True}}})
    assert rules.allows({"uid": "u"}, ("a", "b", "c"), "read")            # granted by the ancestor
    assert not rules.allows({"uid": "v"}, ("a",), "read")
    assert not rules.allows(None, ("a",), "read")                         # auth.uid on null: false
    assert rules.allows({"uid": "v"}, ("a", "v", "deep"), "write")
    assert not rules.allows({"uid": "v"}, ("a", "u"), "write")
    assert not rules.allows({"uid": "v"}, ("a",), "write")
    assert rules.allows(None, ("open", "x"), "read")


@pytest.mark.parametrize("expr,auth,expected", [
    ("auth != null && auth.token.robot === 'r1'", {"uid": "x", "token": {"robot": "r1"}}, True),
    ("auth != null && auth.token.robot === 'r1'", {"uid": "x", "token": {"robot": "r2"}}, False),
    ("!(auth == null) || false", {"uid": "x"}, True),
    ("auth.uid + '-' == 'x-'", {"uid": "x"}, True),
    ("now > 1000", None, True),
    ("auth.uid", {"uid": "x"}, False),                                    # not a boolean: denied
])
def test_rule_expressions(expr, auth, expected):
    assert Rules({"rules": {".read": expr}}).allows(auth, (), "read") is expected


@pytest.mark.parametrize("doc", [
    {"rules": {".read": "root.child('a').exists()"}},
    {"rules": {".read": "data.val() == 1"}},
    {"rules": {".validate": "newData.isNumber()"}},
    {"rules": {"a": {".write": "$x == 'y'"}}},
    {"rules": {".read": "auth != "}},
    {"rules": {".read": 5}},
    {"not-rules": {}},
])
def test_unsupported_or_broken_rules_fail_at_load(doc):
    with pytest.raises(RulesError):
        Rules(doc)


def test_a_listener_that_falls_behind_is_cut_and_others_keep_their_events():
    from sim.rtdb.store import Database

    db = Database(max_listener_events=10)
    slow, initial = db.subscribe(("robots",))
    other, _ = db.subscribe(("elsewhere",))
    assert initial == "null"                                      # serialised JSON
    for i in range(20):
        db.put(("robots", "r", "x"), i)
    assert slow.overflowed and slow.events.qsize() == 10
    assert not other.overflowed and other.events.empty()          # not its path: nothing queued
    db.put(("elsewhere",), 1)
    assert other.next(0.1) == ("put", (), "1")
    db.close()
    with pytest.raises(Exception, match="closed"):
        db.put(("a",), 1)


def test_the_journal_compacts_while_running_and_replays_to_the_same_tree(tmp_path):
    from sim.rtdb.store import Database

    path = tmp_path / "db.jsonl"
    db = Database(path, compact_slack_bytes=2000)
    for i in range(300):
        db.patch(("robots", "r"), {f"runs/a/samples/{sample_key(i)}": {"i": i, "x": i * 0.5},
                                   "status": {"i": i}})
        if i % 50 == 0:
            db.put(("robots", "r", "runs", "a", "samples", sample_key(i)), None)     # deletes too
    live = tree.render(db.get(()))
    assert db.compactions > 2                 # compacted while running (and once at open)
    db.abandon()                              # as if killed: no compaction at close
    again = Database(path)
    assert tree.render(again.get(())) == live
    assert again.skipped_journal_lines == 0
    again.close()
