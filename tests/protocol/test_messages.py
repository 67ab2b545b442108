"""Zenoh payload codecs: round-trips (hypothesis) and clear errors on garbage."""

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.errors import MessageError
from protocol.messages import (
    LINK_STATES,
    MAX_COUNTERS,
    MAX_PAYLOAD_BYTES,
    REQUIRED_COUNTERS,
    CompanionReport,
    GroundFix,
    Plan,
    TruthSample,
    UavState,
    decode,
    decode_as,
    encode,
)

ids = st.text(alphabet="abcdefghijklmnopqrstuvwxyz0123456789_-", min_size=1, max_size=20)
stamps = st.floats(min_value=0.0, max_value=4.0e9, allow_nan=False)
seqs = st.integers(min_value=0, max_value=2**40)
coords = st.floats(min_value=-1.0e5, max_value=1.0e5, allow_nan=False)
vec3 = st.tuples(coords, coords, coords)

fixes = st.builds(
    GroundFix,
    id=ids,
    lat_deg=st.floats(-90, 90),
    lon_deg=st.floats(-180, 180),
    alt_m=st.floats(-100, 5000),
    accuracy_m=st.floats(0.01, 100),
    seq=seqs,
    stamp_s=stamps,
)
truths = st.builds(TruthSample, id=ids, position_m=vec3, seq=seqs, stamp_s=stamps)
states = st.builds(
    UavState,
    uav_id=st.integers(1, 255),
    position_m=vec3,
    heading_rad=st.floats(-7, 7),
    turn_rate_rad_s=st.floats(-1, 1),
    speed_m_s=st.floats(0, 60),
    mode=st.sampled_from(["GUIDED", "LOITER", "RTL"]),
    seq=seqs,
    stamp_s=stamps,
)


counter_names = st.text(alphabet="abcdefghijklmnopqrstuvwxyz0123456789_", min_size=1,
                        max_size=64)


@st.composite
def reports(draw):
    counters = draw(st.dictionaries(counter_names, st.integers(0, 2**63 - 1), max_size=40))
    for name in REQUIRED_COUNTERS:
        counters.setdefault(name, draw(st.integers(0, 2**40)))
    return CompanionReport(
        uav_id=draw(st.integers(1, 255)), tick=draw(seqs),
        link=draw(st.sampled_from(LINK_STATES)),
        peers_used=tuple(draw(st.lists(st.integers(1, 255), unique=True, max_size=10))),
        plan_seq=draw(seqs), counters=counters, final=draw(st.booleans()), seq=draw(seqs),
        stamp_s=draw(stamps))


@st.composite
def plans(draw):
    n = draw(st.integers(1, 12))
    t0 = draw(st.floats(1.0e9, 2.0e9))
    steps = draw(st.lists(st.floats(0.01, 10), min_size=n, max_size=n))
    times = tuple(t0 + sum(steps[: i + 1]) for i in range(n))
    if any(b <= a for a, b in zip(times, times[1:], strict=False)):
        times = tuple(t0 + i + 1.0 for i in range(n))
    return Plan(
        uav_id=draw(st.integers(1, 255)),
        times_s=times,
        positions_m=tuple(draw(vec3) for _ in range(n)),
        commands_rad_s=tuple(draw(st.lists(st.sampled_from([-0.2, -0.1, 0.0, 0.1, 0.2]),
                                            max_size=10))),
        cost=draw(st.floats(0, 1e12)),
        metric=draw(st.sampled_from(["gmc", "wcc", "mgmc"])),
        beta=draw(st.integers(0, 40)),
        seq=draw(seqs),
        stamp_s=t0,
    )


@settings(max_examples=200)
@given(st.one_of(fixes, truths, states, plans(), reports()))
def test_encode_decode_round_trips(msg):
    assert decode(encode(msg)) == msg
    assert decode_as(type(msg), encode(msg)) == msg


def good_fix() -> dict:
    return json.loads(encode(GroundFix("g1", 52.0, 4.36, 1.5, 3.0, 7, 1.7e9)))


@pytest.mark.parametrize(
    "mutate, where",
    [
        (lambda d: d.pop("lat_deg"), "lat_deg: missing"),
        (lambda d: d.update(lat_deg="52"), "lat_deg: expected a number"),
        (lambda d: d.update(lat_deg=1e300), "lat_deg: must be <="),
        (lambda d: d.update(accuracy_m=0), "accuracy_m"),
        (lambda d: d.update(seq=-1), "seq"),
        (lambda d: d.update(seq=True), "seq"),
        (lambda d: d.update(v=2), "v: unsupported"),
        (lambda d: d.update(type="bogus"), "type"),
        (lambda d: d.update(extra=1), "extra: unknown field"),
        (lambda d: d.update(id="a/b"), "id"),
        (lambda d: d.update(stamp_s=-5), "stamp_s"),
    ],
)
def test_bad_fields_are_named(mutate, where):
    d = good_fix()
    mutate(d)
    with pytest.raises(MessageError) as err:
        decode(json.dumps(d).encode())
    assert where in str(err.value)


@pytest.mark.parametrize(
    "payload",
    [
        b"",
        b"\xff\xfe\x00",
        b"{",
        b'{"v":1,"type":"gps","lat_deg":NaN}',
        b'{"v":1,"type":"gps","lat_deg":Infinity}',
        b"[1,2,3]",
        b"null",
        b"[" * 5000 + b"]" * 5000,
        b" " * (MAX_PAYLOAD_BYTES + 1),
    ],
)
def test_garbage_gives_the_clear_error(payload):
    with pytest.raises(MessageError):
        decode(payload)


@settings(max_examples=300)
@given(st.binary(max_size=300))
def test_random_bytes_never_crash(data):
    try:
        decode(data)
    except MessageError:
        pass


@settings(max_examples=300)
@given(st.integers(0, 200), st.integers(0, 255))
def test_truncated_or_flipped_payloads_never_crash(cut, byte):
    data = bytearray(encode(GroundFix("g1", 52.0, 4.36, 1.5, 3.0, 7, 1.7e9)))
    mutated = bytes(data[: cut % len(data)])
    flipped = bytearray(data)
    flipped[cut % len(data)] = byte
    for candidate in (mutated, bytes(flipped)):
        try:
            decode(candidate)
        except MessageError:
            pass


def test_plan_checks_shapes_and_order():
    plan = Plan(1, (10.0, 11.0), ((0, 0, 100), (1, 0, 100)), (0.1,), 5.0, "mgmc", 2, 0, 9.0)
    d = json.loads(encode(plan))
    d["positions_m"] = d["positions_m"][:1]
    with pytest.raises(MessageError, match="positions_m"):
        decode(json.dumps(d))
    d = json.loads(encode(plan))
    d["times_s"] = [11.0, 10.0]
    with pytest.raises(MessageError, match="strictly increasing"):
        decode(json.dumps(d))


def test_decode_as_checks_the_type():
    data = encode(TruthSample("g1", (1.0, 2.0, 1.5), 0, 5.0))
    with pytest.raises(MessageError, match="expected 'gps'"):
        decode_as(GroundFix, data)


def test_encoder_refuses_nan():
    with pytest.raises(MessageError):
        encode(TruthSample("g1", (math.nan, 0.0, 0.0), 0, 5.0))


def good_report() -> dict:
    counters = {name: 3 for name in REQUIRED_COUNTERS}
    return json.loads(encode(CompanionReport(2, 7, "engaged", (1, 3), 6, counters, False, 7,
                                             1.7e9)))


@pytest.mark.parametrize(
    "mutate, where",
    [
        (lambda d: d["counters"].pop("plan_conflicts"), "counters.plan_conflicts: missing"),
        (lambda d: d["counters"].update(plans_made=-1), "counters.plans_made"),
        (lambda d: d["counters"].update(plans_made=1.0), "counters.plans_made"),
        (lambda d: d["counters"].update({"Ticks": 1}), "counters: invalid counter name"),
        (lambda d: d["counters"].update({"a" * 65: 1}), "counters: invalid counter name"),
        (lambda d: d["counters"].update({f"c{i}": 0 for i in range(MAX_COUNTERS)}),
         "counters: too many"),
        (lambda d: d.update(counters=[]), "counters: expected an object"),
        (lambda d: d.update(peers_used=[1, 1]), "peers_used[1]: UAV 1 listed twice"),
        (lambda d: d.update(peers_used=[0]), "peers_used[0]"),
        (lambda d: d.update(peers_used=list(range(1, 256)) + [1]), "peers_used: too many"),
        (lambda d: d.update(link="flying"), "link: must be one of"),
        (lambda d: d.update(tick=-1), "tick"),
        (lambda d: d.pop("plan_seq"), "plan_seq: missing"),
        (lambda d: d.update(final=1), "final: expected true or false"),
    ],
)
def test_bad_report_fields_are_named(mutate, where):
    d = good_report()
    mutate(d)
    with pytest.raises(MessageError) as err:
        decode(json.dumps(d).encode())
    assert where in str(err.value)


def test_the_largest_report_fits_a_payload():
    # MAX_COUNTERS names of the longest length with the largest values, every UAV a peer.
    counters = {f"{i:03d}" + "x" * 61: 2**63 - 1 for i in range(MAX_COUNTERS - 4)}
    counters.update({name: 2**63 - 1 for name in REQUIRED_COUNTERS})
    big = CompanionReport(255, 2**63 - 1, "engaging", tuple(range(1, 256)), 2**63 - 1,
                          counters, True, 2**63 - 1, 1.0e11)
    assert len(encode(big)) < MAX_PAYLOAD_BYTES // 2


# Two encoders, one output (protocol.messages): msgspec where it writes json's bytes,
# json itself elsewhere. Any JSON value a message can hold, with floats across the whole
# double range and its boundaries, and strings with quotes, escapes and non-ASCII.
_edge_floats = st.sampled_from([
    0.0, -0.0, 1e-4, -1e-4, 9.999999999999999e-05, 1e-5, 1e16, -1e16, 9999999999999998.0,
    1e15, 1e17, 0.1, 1 / 3, 5e-324, 1.7976931348623157e308, math.nan, math.inf, -math.inf])
_any_magnitude = st.builds(lambda m, e: m * 10.0**e, st.floats(-10.0, 10.0), st.integers(-12, 20))
_json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats() | _edge_floats
    | _any_magnitude
    | st.text(max_size=8) | st.sampled_from(["g1", 'a"b', "x\\y", "\x7f", "t\tab", "é", "\ud800"]),
    lambda inner: st.lists(inner, max_size=4) | st.tuples(inner, inner)
    | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12)


@settings(max_examples=2000, deadline=None)
@given(st.dictionaries(st.sampled_from(["v", "type", "id", "lat_deg", "position_m", "counters"]),
                       _json_values, max_size=6))
def test_both_encoders_write_json_dumps_bytes(obj):
    from protocol.messages import _json_bytes

    try:
        want = json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
    except ValueError:
        with pytest.raises(ValueError):
            _json_bytes(obj)
        return
    assert _json_bytes(obj) == want


def test_genuine_messages_take_the_msgspec_encoder():
    from protocol.messages import _plain_for_msgspec

    fix = GroundFix("g1", 52.0116, 4.3571, 43.2, 2.5, 17, 1767225600.5)
    truth = TruthSample("g1", (12.5, -3.25, 1.5), 3, 1767225600.5)
    for msg in (fix, truth):
        assert _plain_for_msgspec(json.loads(encode(msg)).values())
    assert not _plain_for_msgspec([1e-5]) and not _plain_for_msgspec(["é"])
