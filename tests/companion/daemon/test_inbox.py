"""The input edge: per-key bounds, fair service, memory bound, shed counters."""

from __future__ import annotations

import threading

import pytest

from companion.daemon.inbox import ENTRY_BYTES, Inbox, InboxLimits
from protocol.messages import Oversized

KNOWN = ("fix/g1", "fix/g2", "plan/2")


def _drain(inbox: Inbox) -> list[tuple[str, str, object, float]]:
    out = []
    while (item := inbox.pop()) is not None:
        out.append(item)
    return out


def test_a_key_keeps_its_newest_samples_in_order():
    inbox = Inbox(KNOWN, InboxLimits(depth=4), clock=lambda: 7.0)
    for i in range(10):
        inbox.put("fix", "fix/g1", b"%d" % i)
    items = _drain(inbox)
    assert [v for _, _, v, _ in items] == [b"6", b"7", b"8", b"9"]
    assert all(t == 7.0 and lane == "fix" for lane, _, _, t in items)
    assert inbox.shed() == {"shed_fix_known_superseded": 6}


def test_keys_are_served_in_turn_known_ones_first():
    inbox = Inbox(KNOWN)
    for i in range(3):
        inbox.put("fix", "fix/other", b"o%d" % i)
    for i in range(3):
        inbox.put("fix", "fix/g1", b"a%d" % i)
        inbox.put("plan", "plan/2", b"p%d" % i)
    order = [v for _, _, v, _ in _drain(inbox)]
    assert order == [b"a0", b"p0", b"a1", b"p1", b"a2", b"p2", b"o0", b"o1", b"o2"]


def test_one_flooding_key_cannot_starve_the_others():
    inbox = Inbox(KNOWN, InboxLimits(depth=64))
    for i in range(10_000):
        inbox.put("fix", "fix/g1", b"x" * 1000)
        if i % 1000 == 0:
            inbox.put("fix", "fix/g2", b"genuine %d" % i)
    served = _drain(inbox)[:20]  # the first pass of the loop's budget
    g2 = [v for _, k, v, _ in served if k == "fix/g2"]
    assert len(g2) == 10 and g2[0] == b"genuine 0"  # every genuine sample, in order


def test_a_genuine_fix_outlives_large_samples_on_its_own_key():
    inbox = Inbox(KNOWN, InboxLimits(key_bytes=128 * 1024))
    inbox.put("fix", "fix/g1", b"genuine")
    for _ in range(100):
        inbox.put("fix", "fix/g1", b"x" * 64_000)
    values = [v for _, _, v, _ in _drain(inbox)]
    assert values[0] == b"genuine" and len(values) == 3  # it and two 64 KB samples
    assert inbox.shed() == {"shed_fix_known_bytes": 98}


def test_other_keys_are_capped_and_known_ones_always_have_room():
    inbox = Inbox(KNOWN, InboxLimits(max_keys=8))
    for i in range(100):
        inbox.put("fix", f"fix/forged{i}", b"f")
    inbox.put("fix", "fix/g2", b"genuine")
    keys = [k for _, k, _, _ in _drain(inbox)]
    assert keys[0] == "fix/g2" and len(keys) == 9
    assert inbox.shed() == {"shed_fix_other_keys": 92}


def test_memory_is_bounded_at_any_input_rate():
    limits = InboxLimits(depth=64, key_bytes=128 * 1024, max_keys=16)
    inbox = Inbox(KNOWN, limits)
    assert inbox.bound_bytes == (16 + len(KNOWN)) * 128 * 1024
    for i in range(20_000):
        inbox.put("plan", f"plan/{i % 40}", b"x" * 65_000)
        inbox.put("fix", KNOWN[i % 2], b"y" * 65_000)
        inbox.put("alive", f"alive/{i}", True)
        inbox.put("fix", "fix/g1", Oversized(10 * 2**20, 65_536))
        assert inbox.bytes <= inbox.bound_bytes
    assert inbox.peak_bytes <= inbox.bound_bytes
    n = len(inbox)
    assert n == len(_drain(inbox)) and inbox.bytes == 0 and len(inbox) == 0
    shed = inbox.shed()
    assert set(shed) >= {"shed_plan_other_keys", "shed_plan_other_bytes", "shed_fix_known_bytes",
                         "shed_alive_other_keys"}, shed


def test_an_oversized_record_is_charged_as_bookkeeping_only():
    inbox = Inbox(KNOWN)
    inbox.put("fix", "fix/g1", Oversized(10 * 2**20, 65_536))
    assert inbox.bytes == ENTRY_BYTES


def test_concurrent_producers_lose_nothing_below_the_bounds():
    inbox = Inbox(KNOWN, InboxLimits(depth=10_000, key_bytes=2**30))

    def produce(k: int) -> None:
        for i in range(2000):
            inbox.put("fix", f"fix/t{k}", b"%d" % i)

    threads = [threading.Thread(target=produce, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    items = _drain(inbox)
    assert len(items) == 8000 and not inbox.shed()
    for k in range(4):
        mine = [int(v) for _, key, v, _ in items if key == f"fix/t{k}"]
        assert mine == list(range(2000))  # per key in order


@pytest.mark.parametrize("field", ["depth", "key_bytes", "max_keys"])
def test_limits_are_validated(field):
    with pytest.raises(ValueError, match=field):
        InboxLimits(**{field: 0})


def test_a_wildcard_put_reaches_each_lane_as_its_own():
    # A put on relay/v1/f/uav/** matches both the plan and the state subscriber.
    inbox = Inbox(KNOWN)
    key = "relay/v1/f/uav/**"
    inbox.put("plan", key, b"p")
    inbox.put("state", key, b"s")
    got = sorted((lane, value) for lane, _, value, _ in iter(inbox.pop, None))
    assert got == [("plan", b"p"), ("state", b"s")]
