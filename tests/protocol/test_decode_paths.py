"""The typed fast decoder accepts exactly what the hand-written reference accepts.

`protocol.messages.decode` tries msgspec first and falls back on the reference for
anything msgspec refuses. The contract checked here, on the hardening fuzz, on
hypothesis-mutated genuine payloads and on every bound: whenever the fast path returns
a message, the reference returns the same one (same type, same values, bit for bit);
and `decode` / `decode_as` give the reference's verdict, message or error text, always.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.errors import MessageError
from protocol.messages import (
    REQUIRED_COUNTERS,
    CompanionReport,
    GroundFix,
    Plan,
    TruthSample,
    UavState,
    _decode_fast,
    decode,
    decode_as,
    decode_reference,
    encode,
)
from protocol.scenario import load_scenario
from tests.hardening.fuzz_inputs import Fuzzer, good_fix, good_plan
from tests.processes import ROOT

CLASSES = (GroundFix, TruthSample, Plan, UavState, CompanionReport)


def _verdict(fn, *args):
    try:
        return "ok", repr(fn(*args))
    except MessageError as exc:
        return "error", str(exc)


def _check(data: bytes) -> None:
    ref = _verdict(decode_reference, data)
    fast = _decode_fast(data)
    if fast is not None:
        assert ref == ("ok", repr(fast)), (data[:300], ref, fast)
    assert _verdict(decode, data) == ref, data[:300]
    for cls in CLASSES:
        expected = ref
        if ref[0] == "ok" and not ref[1].startswith(cls.__name__ + "("):
            expected = _verdict(decode_as, cls, data)  # the type error, from the reference
            assert expected[0] == "error" and expected[1].startswith("type:")
        got = _verdict(decode_as, cls, data)
        assert got == expected, (cls, data[:300], got, expected)
        fast_cls = _decode_fast(data, cls)
        if fast_cls is not None:
            assert isinstance(fast_cls, cls) and repr(fast_cls) == ref[1]


def test_the_hardening_fuzz_gets_the_same_verdicts():
    s = load_scenario(ROOT / "sitl_sim" / "scenarios" / "default.json")
    fuzz = Fuzzer(np.random.default_rng(8), fleet="default", origin=s.origin,
                  vehicles=tuple(g.id for g in s.ground), peer_id=2, fleet_ids=(1, 2, 3),
                  own_id=1)
    fixes = [good_fix("default", s.origin, "g1", 10.0 * i, 5.0, 1.7e9 + i, i)
             for i in range(5)]
    plans = [good_plan("default", 2, (0.0, 0.0, 100.0), 1.7e9 + i, i) for i in range(5)]
    for _, payload in fixes + plans:
        assert _decode_fast(payload) is not None  # genuine input takes the fast path
        _check(payload)
    for _ in range(1500):
        _check(fuzz.gps(1.7e9, fixes).payload)
        _check(fuzz.plan(1.7e9, plans).payload)


_VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**70), 2**70),
    st.floats(allow_nan=False, allow_infinity=False), st.text(max_size=8),
    st.sampled_from([0, 1, -1, 1.0, -0.0, 255, 256, 2**63 - 1, 2**63, 90.0, 90.0000001, -90.0,
                     180.0, 1e4, 1e4 + 1e-9, 1e5, 1e6, 1e6 + 1e-6, 1e11, 1e11 * (1 + 1e-15),
                     10.0, -10.0, 10.000001, 1e308, 1e3, "gps", "plan", "mgmc", "g1", "g/1",
                     "a" * 64, "a" * 65, "", [], {}, [1.0, 2.0, 3.0], [[0.0, 0.0, 0.0]]]),
    st.lists(st.floats(-1e7, 1e7), max_size=4),
)

_GENUINE = [
    GroundFix("g1", 52.01, 4.35, 0.5, 3.0, 7, 1.7e9),
    TruthSample("g1", (1.0, -2.0, 0.0), 3, 1.7e9),
    Plan(2, (1.7e9, 1.7e9 + 0.5, 1.7e9 + 5.0), ((0.0, 0.0, 100.0), (10.0, 0.0, 100.0),
         (100.0, 0.0, 100.0)), (0.1, -0.1), 12.5, "mgmc", 3, 9, 1.7e9),
    UavState(2, (1.0, 2.0, 100.0), 0.5, 0.01, 20.0, "GUIDED", 4, 1.7e9),
    CompanionReport(2, 9, "engaged", (1, 3), 8, {**{n: 4 for n in REQUIRED_COUNTERS},
                                                 "shed_fix_other_keys": 2}, True, 9, 1.7e9),
]


@settings(max_examples=600, deadline=None)
@given(which=st.integers(0, len(_GENUINE) - 1),
       edits=st.lists(st.tuples(st.integers(0, 20), _VALUES), min_size=1, max_size=3),
       drop=st.booleans(), duplicate=st.booleans(), spaces=st.booleans())
def test_mutated_genuine_payloads_get_the_same_verdicts(which, edits, drop, duplicate, spaces):
    obj = json.loads(encode(_GENUINE[which]))
    names = list(obj)
    for index, value in edits:
        name = names[index % len(names)] if index < 16 else f"extra{index}"
        obj[name] = value
    if drop:
        obj.pop(names[edits[0][0] % len(names)], None)
    text = json.dumps(obj, separators=(", ", ": ") if spaces else (",", ":"))
    if duplicate:  # the same key twice: JSON parsers keep the last
        name, value = names[edits[-1][0] % len(names)], edits[-1][1]
        text = text[:-1] + f',"{name}":{json.dumps(value)}' + "}"
    _check(text.encode())


@pytest.mark.parametrize("field, ok, bad", [
    ("lat_deg", 90.0, 90.00000000000001), ("lat_deg", -90.0, -90.00000000000001),
    ("lon_deg", 180.0, 180.00000000000003), ("alt_m", -1.0e4, -1.0000000000000002e4),
    ("alt_m", 1.0e5, 1.0000000000000001e5), ("accuracy_m", 5e-324, 0.0),
    ("accuracy_m", 1.0e4, 1.0000000000000002e4), ("seq", 2**63 - 1, 2**63), ("seq", 0, -1),
    ("stamp_s", 0.0, -5e-324), ("stamp_s", 1.0e11, 1.0000000000000002e11),
    ("id", "a" * 64, "a" * 65), ("id", "g-1_x", "g 1"), ("seq", 5, 5.0), ("v", 1, 2),
])
def test_every_bound_is_where_the_reference_puts_it(field, ok, bad):
    for value, accepted in ((ok, True), (bad, False)):
        obj = json.loads(encode(_GENUINE[0]))
        obj[field] = value
        data = json.dumps(obj).encode()
        assert (_verdict(decode_reference, data)[0] == "ok") is accepted, (field, value)
        _check(data)


@pytest.mark.parametrize("data", [
    b"", b"{}", b"[]", b"null", b"\xef\xbb\xbf{}", b'{"v":1,"type":"gps"}' + b" " * 70_000,
    b'{"v":1,"type":"gps","id":"g\\ud800","lat_deg":1,"lon_deg":1,"alt_m":1,'
    b'"accuracy_m":1,"seq":1,"stamp_s":1}',
    b'{"v":1,"type":"gps","id":"g1","lat_deg":1,"lon_deg":1,"alt_m":1,"accuracy_m":1,'
    b'"seq":1,"stamp_s":1' + b"0" * 400 + b"}",
    b'{"v":1.0,"type":"gps","id":"g1","lat_deg":1,"lon_deg":1,"alt_m":1,"accuracy_m":1,'
    b'"seq":1,"stamp_s":1}',
    b'{"type":"gps","v":1,"id":"g1","lat_deg":1,"lon_deg":1,"alt_m":1,"accuracy_m":1,'
    b'"seq":1,"stamp_s":1,"type":"plan"}',
    b'{"v":1,"id":"g1","lat_deg":1,"lon_deg":1,"alt_m":1,"accuracy_m":1,"seq":1,"stamp_s":1}',
])
def test_odd_payloads_get_the_same_verdicts(data):
    _check(data)


@pytest.mark.parametrize("counters", [
    {"ticks": 1, "plans_made": 1, "plan_conflicts": 0, "plans_substituted": 0},
    {"ticks": 1, "plans_made": 1, "plan_conflicts": 0},
    {"ticks": 1, "plans_made": 1, "plan_conflicts": 0, "plans_substituted": 0, "x\n": 1},
    {"ticks": 1, "plans_made": 1, "plan_conflicts": 0, "plans_substituted": 2**63},
    {"ticks": 1, "plans_made": 1, "plan_conflicts": 0, "plans_substituted": 0, "": 1},
    {"ticks": True, "plans_made": 1, "plan_conflicts": 0, "plans_substituted": 0},
    {f"c{i}": 0 for i in range(257)},
])
@pytest.mark.parametrize("peers", [[], [1, 2], [2, 2], [0], list(range(1, 257))])
def test_report_bounds_get_the_same_verdicts(counters, peers):
    obj = json.loads(encode(_GENUINE[4]))
    obj.update(counters=counters, peers_used=peers)
    _check(json.dumps(obj).encode())
