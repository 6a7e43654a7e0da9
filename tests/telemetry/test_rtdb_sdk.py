"""The local Realtime Database driven by the real firebase-admin SDK (set, update, push, get, queries,
transaction, listen)."""

from __future__ import annotations

import queue
import threading
import time

import pytest
from firebase_admin import db as fdb
from firebase_admin import exceptions

from protocol.database import sample_key
from sim.rtdb import start

pytestmark = [pytest.mark.telemetry, pytest.mark.timeout(60)]


@pytest.fixture
def rtdb(tmp_path):
    """The SDK's emulator mode sends 'Bearer owner': the database must be started with it allowed."""
    with start(data=tmp_path / "rtdb.jsonl", robots=["clmr-01", "clmr-02"], allow_owner=True) as db:
        yield db


def ref(app, path):
    return fdb.reference(path, app=app)


def test_set_get_update_delete(admin_app):
    r = ref(admin_app, "/robots/clmr-01/status")
    r.set({"x": 1.5, "armed": True, "list": [10, 20, 30], "gone": None, "empty": {}})
    assert r.get() == {"x": 1.5, "armed": True, "list": [10, 20, 30]}
    r.update({"x": 2.5, "nested/deep": "v"})
    assert r.get() == {"x": 2.5, "armed": True, "list": [10, 20, 30], "nested": {"deep": "v"}}
    r.child("armed").delete()
    assert r.child("armed").get() is None
    r.update({"list": None, "nested/deep": None})
    assert r.get() == {"x": 2.5}
    assert ref(admin_app, "/robots").get(shallow=True) == {"clmr-01": True}


def test_push_ids_are_unique_and_time_ordered(admin_app):
    r = ref(admin_app, "/log")
    keys = [r.push({"n": n}).key for n in range(30)]
    assert len(set(keys)) == 30 and keys == sorted(keys)
    assert [v["n"] for _, v in sorted(r.get().items())] == list(range(30))


def test_order_by_key_with_limit_pages_zero_padded_samples(admin_app):
    samples = ref(admin_app, "/robots/clmr-01/runs/r1/samples")
    samples.update({sample_key(i): {"i": i} for i in range(120)})
    last = samples.order_by_key().limit_to_last(5).get()
    assert list(last) == [sample_key(i) for i in range(115, 120)]
    first = samples.order_by_key().limit_to_first(3).get()
    assert [v["i"] for v in first.values()] == [0, 1, 2]
    page = samples.order_by_key().end_at(sample_key(99)).limit_to_last(4).get()
    assert [v["i"] for v in page.values()] == [96, 97, 98, 99]
    window = samples.order_by_key().start_at(sample_key(10)).end_at(sample_key(12)).get()
    assert [v["i"] for v in window.values()] == [10, 11, 12]
    # zero-padded keys are never rendered as an array, even when they start at 0
    assert isinstance(samples.get(), dict)


def test_order_by_child_and_value(admin_app):
    r = ref(admin_app, "/scores")
    r.set({"a": {"v": 3}, "b": {"v": 1}, "c": {"v": 2}, "d": {"w": 0}})
    assert list(r.order_by_child("v").limit_to_first(2).get()) == ["d", "b"]   # null first
    assert list(r.order_by_child("v").start_at(2).get()) == ["c", "a"]
    ref(admin_app, "/vals").set({"x": 5, "y": "s", "z": True})
    assert list(ref(admin_app, "/vals").order_by_value().get()) == ["z", "x", "y"]


def test_etag_and_conditional_writes(admin_app):
    r = ref(admin_app, "/robots/clmr-01/counter")
    r.set(1)
    value, tag = r.get(etag=True)
    assert value == 1 and tag
    changed, _, _ = r.get_if_changed(tag)
    assert changed is False
    ok, _, _ = r.set_if_unchanged(tag, 2)
    assert ok and r.get() == 2
    ok, current, new_tag = r.set_if_unchanged(tag, 3)          # stale tag: refused, current value back
    assert not ok and current == 2 and new_tag != tag
    assert r.get() == 2


def test_transaction_retries_against_a_concurrent_writer(admin_app):
    r = ref(admin_app, "/robots/clmr-01/count")
    r.set(0)
    calls = []

    def bump(value):
        calls.append(value)
        if len(calls) == 1:                                # someone else writes between read and write
            r.set(100)
        return (value or 0) + 1

    assert r.transaction(bump) == 101
    assert r.get() == 101
    assert calls == [0, 100]                               # the 412 made the SDK retry once


def test_concurrent_transactions_lose_no_increment(admin_app):
    r = ref(admin_app, "/counter")
    r.set(0)
    errors = []

    def worker():
        try:
            for _ in range(10):
                r.transaction(lambda v: (v or 0) + 1)
        except Exception as exc:  # noqa: BLE001 (reported below)
            errors.append(exc)

    threads = [threading.Thread(target=worker) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert r.get() == 30


def test_listen_gets_initial_put_then_puts_and_patches_in_order(admin_app, rtdb):
    r = ref(admin_app, "/robots/clmr-01")
    r.child("status").set({"x": 0})
    events: queue.Queue = queue.Queue()
    reg = r.listen(lambda e: events.put((e.event_type, e.path, e.data)))
    try:
        assert events.get(timeout=5) == ("put", "/", {"status": {"x": 0}})
        r.child("status/x").set(1)
        r.update({"status/y": 2, "forwarder/sent": 5})
        ref(admin_app, "/robots").update({"clmr-01/status/z": 3})     # a write above the listener
        ref(admin_app, "/elsewhere").set(1)                            # not under it: no event
        r.child("status").delete()
        got = [events.get(timeout=5) for _ in range(4)]
        assert got == [
            ("put", "/status/x", 1),
            ("patch", "/", {"status/y": 2, "forwarder/sent": 5}),
            ("put", "/", {"status": {"x": 1, "y": 2, "z": 3}, "forwarder": {"sent": 5}}),
            ("put", "/status", None),
        ]
        assert events.empty()
    finally:
        t0 = time.monotonic()
        reg.close()
        assert time.monotonic() - t0 < 3            # keep-alives make close() return quickly


def test_admin_errors_are_firebase_errors_not_crashes(admin_app):
    with pytest.raises(ValueError):
        ref(admin_app, "/bad.key")                  # the SDK itself refuses
    r = ref(admin_app, "/robots/clmr-01")
    with pytest.raises(exceptions.InvalidArgumentError):
        r.child("samples").order_by_key().start_at(5).get()   # "$key" bounds must be strings
    assert r.get() is None
