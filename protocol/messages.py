"""JSON payloads carried over Zenoh, schema version 1.

Every payload is one UTF-8 JSON object with:

    "v":       schema version (1)
    "type":    "gps" | "truth" | "plan" | "state" | "diag"
    "seq":     sender's sequence number, a non-negative integer, +1 per message
    "stamp_s": UNIX time in seconds when the sender produced it

plus its own fields (units in the names):

    GroundFix    id, lat_deg, lon_deg, alt_m, accuracy_m      (WGS84, 1-sigma metres)
    TruthSample  id, position_m [e, n, u]                     (local ENU)
    Plan         uav_id, times_s [T], positions_m [T][3], commands_rad_s [N],
                 cost, metric, beta                           (times are UNIX seconds)
    UavState     uav_id, position_m, heading_rad, turn_rate_rad_s, speed_m_s, mode
    CompanionReport  uav_id, tick, link, peers_used [k], plan_seq, counters {name: n},
                     final (true on the last one, sent at shutdown)
                                                              (a companion's diagnostics)

The messages are frozen msgspec Structs (immutable, built in a fifth of a frozen
dataclass's time: a fix is built by its sender, checked by `encode` and decoded by
every companion). `encode` turns a message into bytes; `decode` (or the typed `decode_as`) validates
strictly and raises `MessageError` naming the field for anything malformed: not UTF-8,
not JSON, NaN or infinity, a wrong type, a missing or unknown field, an absurd value, or
a payload over `MAX_PAYLOAD_BYTES`. Receivers log, count and drop such payloads.
A transport hands on a sample larger than its limit as an `Oversized` record of its
size instead of its bytes (`protocol.links.bus`), so that a flood of huge samples is
never copied; receivers count it as one more invalid payload.

Two decoders, one verdict. The reference is hand-written (`decode_reference`, on
`protocol.fields`): it says what is valid and names the bad field. In front of it,
`decode` first tries a typed msgspec decoder that parses and checks types, ranges,
lengths and unknown fields in one pass in C (a GroundFix in about 2 us instead of
20), then runs the checks msgspec cannot express (id characters, strictly increasing
times, one position per time). A payload it accepts is one the reference accepts,
with the same values; anything it refuses, for whatever reason, goes to the reference,
which gives the error. So the accepted set and every error message are the
reference's (tests/protocol/test_decode_paths.py compares the two on fuzzed, mutated
and boundary payloads); malformed input costs both decoders.
"""

from __future__ import annotations

import json
import re
import sys
from dataclasses import dataclass
from typing import Annotated, Literal, TypeVar

import msgspec

from protocol.errors import MessageError, fmt_value
from protocol.fields import Fields

__all__ = [
    "decode_reference",
    "SCHEMA_VERSION",
    "MAX_PAYLOAD_BYTES",
    "MAX_COORD_M",
    "Oversized",
    "GroundFix",
    "TruthSample",
    "Plan",
    "UavState",
    "CompanionReport",
    "LINK_STATES",
    "REQUIRED_COUNTERS",
    "MAX_COUNTERS",
    "Message",
    "encode",
    "decode",
    "decode_as",
]

SCHEMA_VERSION = 1
MAX_PAYLOAD_BYTES = 64 * 1024
MAX_COORD_M = 1.0e6  # |ENU coordinate| beyond 1000 km is not a relay mission
MAX_PLAN_POINTS = 256
_MIN_STAMP_S = 0.0
_MAX_STAMP_S = 1.0e11  # far beyond any real UNIX time, well inside float precision
# CompanionReport: the autopilot link states (companion.core.LinkState), the
# counters every report carries, and the bounds that keep a report under ~25 kB.
LINK_STATES = ("waiting", "engaging", "engaged", "yielded", "lost")
REQUIRED_COUNTERS = ("ticks", "plans_made", "plan_conflicts", "plans_substituted")
MAX_COUNTERS = 256
MAX_COUNTER_NAME = 64
_COUNTER_NAME = re.compile(rf"[a-z0-9_]{{1,{MAX_COUNTER_NAME}}}")
_MAX_INT = 2**63 - 1


@dataclass(frozen=True)
class Oversized:
    """Stands for a sample too large to copy: its size, and the transport's limit."""

    size_bytes: int
    limit_bytes: int


class GroundFix(msgspec.Struct, frozen=True):
    id: str
    lat_deg: float
    lon_deg: float
    alt_m: float
    accuracy_m: float
    seq: int
    stamp_s: float
    TYPE = "gps"


class TruthSample(msgspec.Struct, frozen=True):
    id: str
    position_m: tuple[float, float, float]
    seq: int
    stamp_s: float
    TYPE = "truth"


class Plan(msgspec.Struct, frozen=True):
    uav_id: int
    times_s: tuple[float, ...]
    positions_m: tuple[tuple[float, float, float], ...]
    commands_rad_s: tuple[float, ...]
    cost: float
    metric: str
    beta: int
    seq: int
    stamp_s: float
    TYPE = "plan"


class UavState(msgspec.Struct, frozen=True):
    uav_id: int
    position_m: tuple[float, float, float]
    heading_rad: float
    turn_rate_rad_s: float
    speed_m_s: float
    mode: str
    seq: int
    stamp_s: float
    TYPE = "state"


class CompanionReport(msgspec.Struct, frozen=True):
    """One companion's diagnostics at one control tick (docs/PROTOCOL.md).

    ``counters`` holds every counter and gauge of the companion's ``counters:`` log line,
    zeros included (the ``shed_*`` ones only once non-zero); ``peers_used`` are the peer
    UAVs of its latest plan request, ``tick`` its control tick index k and ``plan_seq``
    the seq of its latest published Plan (0: none yet). ``final`` marks the last report,
    sent at shutdown.
    """

    uav_id: int
    tick: int
    link: str
    peers_used: tuple[int, ...]
    plan_seq: int
    counters: dict[str, int]
    final: bool
    seq: int
    stamp_s: float
    TYPE = "diag"


Message = GroundFix | TruthSample | Plan | UavState | CompanionReport
M = TypeVar("M", GroundFix, TruthSample, Plan, UavState, CompanionReport)


# -- encoding -----------------------------------------------------------------------------
# Two encoders, one output: the bytes are json.dumps(obj, separators=(",", ":"),
# allow_nan=False) (ASCII, Python's shortest round-trip floats). msgspec writes the same
# bytes ten times faster whenever every float is 0 or has 1e-4 <= |x| < 1e16 (both then
# write the shortest round-trip digits in fixed notation; outside it they spell the
# exponent differently: 1e-05 / 1e-5) and every string is printable ASCII without a quote
# or backslash (nothing to escape). `_plain_for_msgspec` checks that, and anything else
# (NaN, other types, other strings) goes through json itself;
# tests/protocol/test_messages.py compares the two on random and boundary messages.
_JSON_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False)
_MSGSPEC_ENCODER = msgspec.json.Encoder()
_MIN_FIXED, _MAX_FIXED = 1e-4, 1e16  # repr's fixed-notation range of |x|


def _plain_for_msgspec(values) -> bool:
    """Whether msgspec writes each of ``values`` byte for byte as json does (block
    comment above)."""
    for value in values:
        kind = type(value)
        if kind is float:
            if not (value == 0.0 or _MIN_FIXED <= abs(value) < _MAX_FIXED):  # NaN: not
                return False
        elif kind is str:
            if not (value.isascii() and value.isprintable() and '"' not in value
                    and "\\" not in value):
                return False
        elif kind is int or kind is bool:
            if not -2**63 <= value < 2**63:
                return False
        elif kind is tuple or kind is list:
            if not _plain_for_msgspec(value):
                return False
        elif kind is dict:
            if not (all(type(k) is str for k in value) and _plain_for_msgspec(value)
                    and _plain_for_msgspec(value.values())):
                return False
        else:
            return False
    return True


def _json_bytes(obj: dict) -> bytes:
    """json.dumps(obj, separators=(",", ":"), allow_nan=False) as UTF-8 bytes (its keys
    are field names); ValueError for NaN or infinity."""
    if _plain_for_msgspec(obj.values()):
        return _MSGSPEC_ENCODER.encode(obj)
    return _JSON_ENCODER.encode(obj).encode()


def encode(msg: Message) -> bytes:
    """Compact UTF-8 JSON for ``msg``. Raises MessageError if it would not decode."""
    # The fields in order; both encoders write tuples as arrays.
    obj = {"v": SCHEMA_VERSION, "type": msg.TYPE, **msgspec.structs.asdict(msg)}
    try:
        data = _json_bytes(obj)
    except ValueError as exc:
        raise MessageError(msg.TYPE, f"cannot encode: {exc}") from None
    decode(data)  # the encoder never emits what the decoder would refuse
    return data


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not allowed")


_NOT_ID_CHARS = frozenset("/*$?# ")


def _id_ok(value: str) -> bool:
    return bool(value) and len(value) <= 64 and _NOT_ID_CHARS.isdisjoint(value)


def _id(f: Fields, name: str) -> str:
    value = f.string(name)
    if not _id_ok(value):
        f.fail(name, f"invalid id {fmt_value(value)}")
    return value


def _uav_id(f: Fields) -> int:
    return f.integer("uav_id", min=1, max=255)


def _vec3(f: Fields, name: str) -> tuple[float, float, float]:
    v = f.vector(name, 3)
    for i, x in enumerate(v):
        if abs(x) > MAX_COORD_M:
            f.fail(f"{name}[{i}]", f"absurd coordinate {x:g} m")
    return v  # type: ignore[return-value]


def _header(f: Fields) -> tuple[int, float]:
    seq = f.integer("seq", min=0, max=2**63 - 1)
    stamp = f.number("stamp_s", min=_MIN_STAMP_S, max=_MAX_STAMP_S)
    return seq, stamp


def _parse_gps(f: Fields) -> GroundFix:
    seq, stamp = _header(f)
    return GroundFix(
        id=_id(f, "id"),
        lat_deg=f.number("lat_deg", min=-90.0, max=90.0),
        lon_deg=f.number("lon_deg", min=-180.0, max=180.0),
        alt_m=f.number("alt_m", min=-1.0e4, max=1.0e5),
        accuracy_m=f.number("accuracy_m", positive=True, max=1.0e4),
        seq=seq,
        stamp_s=stamp,
    )


def _parse_truth(f: Fields) -> TruthSample:
    seq, stamp = _header(f)
    return TruthSample(id=_id(f, "id"), position_m=_vec3(f, "position_m"), seq=seq,
                       stamp_s=stamp)


def _parse_plan(f: Fields) -> Plan:
    seq, stamp = _header(f)
    uav_id = _uav_id(f)
    times_raw = f.array("times_s", min_len=1)
    if len(times_raw) > MAX_PLAN_POINTS:
        f.fail("times_s", f"too many points ({len(times_raw)} > {MAX_PLAN_POINTS})")
    tf = Fields({}, "times_s", MessageError)
    times = tuple(tf.check_number(t, i, min=_MIN_STAMP_S, max=_MAX_STAMP_S)
                  for i, t in enumerate(times_raw))
    if any(b <= a for a, b in zip(times, times[1:], strict=False)):
        f.fail("times_s", "must be strictly increasing")
    pos_raw = f.array("positions_m")
    if len(pos_raw) != len(times):
        f.fail("positions_m", f"expected {len(times)} points (one per time), got {len(pos_raw)}")
    pf = Fields({}, "positions_m", MessageError)
    positions = tuple(pf.check_vector(p, i, 3) for i, p in enumerate(pos_raw))
    for i, p in enumerate(positions):
        if max(abs(x) for x in p) > MAX_COORD_M:
            f.fail(f"positions_m[{i}]", "absurd coordinate")
    cmd_raw = f.array("commands_rad_s")
    if len(cmd_raw) > MAX_PLAN_POINTS:
        f.fail("commands_rad_s", "too many commands")
    cf = Fields({}, "commands_rad_s", MessageError)
    commands = tuple(cf.check_number(c, i, min=-10.0, max=10.0) for i, c in enumerate(cmd_raw))
    return Plan(
        uav_id=uav_id,
        times_s=times,
        positions_m=positions,  # type: ignore[arg-type]
        commands_rad_s=commands,
        cost=f.number("cost", min=0.0),
        metric=f.string("metric", choices=("gmc", "wcc", "mgmc")),
        beta=f.integer("beta", min=0, max=1_000_000),
        seq=seq,
        stamp_s=stamp,
    )


def _parse_state(f: Fields) -> UavState:
    seq, stamp = _header(f)
    return UavState(
        uav_id=_uav_id(f),
        position_m=_vec3(f, "position_m"),
        heading_rad=f.number("heading_rad", min=-1.0e3, max=1.0e3),
        turn_rate_rad_s=f.number("turn_rate_rad_s", min=-10.0, max=10.0),
        speed_m_s=f.number("speed_m_s", min=0.0, max=1.0e3),
        mode=f.string("mode"),
        seq=seq,
        stamp_s=stamp,
    )


def _parse_diag(f: Fields) -> CompanionReport:
    seq, stamp = _header(f)
    uav_id = _uav_id(f)
    peers_raw = f.array("peers_used")
    if len(peers_raw) > 255:
        f.fail("peers_used", f"too many peers ({len(peers_raw)} > 255)")
    peers = []
    for i, p in enumerate(peers_raw):
        if isinstance(p, bool) or not isinstance(p, int) or not 1 <= p <= 255:
            f.fail(f"peers_used[{i}]", f"expected a UAV id 1..255, got {fmt_value(p)}")
        if p in peers:
            f.fail(f"peers_used[{i}]", f"UAV {p} listed twice")
        peers.append(p)
    raw = f.raw("counters")
    if not isinstance(raw, dict):
        f.fail("counters", f"expected an object, got {fmt_value(raw)}")
    if len(raw) > MAX_COUNTERS:
        f.fail("counters", f"too many counters ({len(raw)} > {MAX_COUNTERS})")
    counters: dict[str, int] = {}
    for name, value in raw.items():
        if not _COUNTER_NAME.fullmatch(name):
            f.fail("counters", f"invalid counter name {fmt_value(name)}: 1-"
                               f"{MAX_COUNTER_NAME} of a-z, 0-9 and _")
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= _MAX_INT:
            f.fail(f"counters.{name}", f"expected an integer 0..2^63-1, got {fmt_value(value)}")
        counters[name] = value
    for name in REQUIRED_COUNTERS:
        if name not in counters:
            f.fail(f"counters.{name}", "missing required counter")
    return CompanionReport(
        uav_id=uav_id,
        tick=f.integer("tick", min=0, max=_MAX_INT),
        link=f.string("link", choices=LINK_STATES),
        peers_used=tuple(peers),
        plan_seq=f.integer("plan_seq", min=0, max=_MAX_INT),
        counters=counters,
        final=f.boolean("final"),
        seq=seq,
        stamp_s=stamp,
    )


_PARSERS = {"gps": _parse_gps, "truth": _parse_truth, "plan": _parse_plan,
            "state": _parse_state, "diag": _parse_diag}


def decode_reference(data: bytes | bytearray | memoryview | str) -> Message:
    """The hand-written strict decoder (module docstring); MessageError naming the
    bad field."""
    if isinstance(data, str):
        data = data.encode()
    raw = bytes(data)
    if len(raw) > MAX_PAYLOAD_BYTES:
        raise MessageError("payload", f"too large ({len(raw)} > {MAX_PAYLOAD_BYTES} bytes)")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MessageError("payload", f"not UTF-8 at byte {exc.start}") from None
    try:
        obj = json.loads(text, parse_constant=_reject_constant)
    except RecursionError:
        raise MessageError("payload", "JSON nested too deeply") from None
    except ValueError as exc:
        raise MessageError("payload", f"not valid JSON: {exc}") from None
    f = Fields(obj, "", MessageError)
    version = f.raw("v")
    if version != SCHEMA_VERSION or isinstance(version, bool):
        f.fail("v", f"unsupported schema version {fmt_value(version)}; expected 1")
    kind = f.string("type", choices=_PARSERS)
    msg = _PARSERS[kind](f)
    f.done()
    return msg


# -- the typed fast path ----------------------------------------------------------------
# The same bounds as the parsers above, as msgspec constraints (Meta: ge/le inclusive,
# gt exclusive). An inclusive bound at the largest double keeps infinity out.
_Stamp = Annotated[float, msgspec.Meta(ge=_MIN_STAMP_S, le=_MAX_STAMP_S)]
_Seq = Annotated[int, msgspec.Meta(ge=0, le=2**63 - 1)]
_UavId = Annotated[int, msgspec.Meta(ge=1, le=255)]
_Coord = Annotated[float, msgspec.Meta(ge=-MAX_COORD_M, le=MAX_COORD_M)]
_Vec3 = tuple[_Coord, _Coord, _Coord]
_Finite = Annotated[float, msgspec.Meta(ge=-sys.float_info.max, le=sys.float_info.max)]


class _FastGps(msgspec.Struct, tag_field="type", tag="gps", forbid_unknown_fields=True):
    v: Literal[1]
    id: str
    lat_deg: Annotated[float, msgspec.Meta(ge=-90.0, le=90.0)]
    lon_deg: Annotated[float, msgspec.Meta(ge=-180.0, le=180.0)]
    alt_m: Annotated[float, msgspec.Meta(ge=-1.0e4, le=1.0e5)]
    accuracy_m: Annotated[float, msgspec.Meta(gt=0.0, le=1.0e4)]
    seq: _Seq
    stamp_s: _Stamp


class _FastTruth(msgspec.Struct, tag_field="type", tag="truth", forbid_unknown_fields=True):
    v: Literal[1]
    id: str
    position_m: _Vec3
    seq: _Seq
    stamp_s: _Stamp


class _FastPlan(msgspec.Struct, tag_field="type", tag="plan", forbid_unknown_fields=True):
    v: Literal[1]
    uav_id: _UavId
    times_s: Annotated[tuple[_Stamp, ...], msgspec.Meta(min_length=1, max_length=MAX_PLAN_POINTS)]
    positions_m: tuple[_Vec3, ...]
    commands_rad_s: Annotated[tuple[Annotated[float, msgspec.Meta(ge=-10.0, le=10.0)], ...],
                              msgspec.Meta(max_length=MAX_PLAN_POINTS)]
    cost: Annotated[float, msgspec.Meta(ge=0.0, le=sys.float_info.max)]
    metric: Literal["gmc", "wcc", "mgmc"]
    beta: Annotated[int, msgspec.Meta(ge=0, le=1_000_000)]
    seq: _Seq
    stamp_s: _Stamp


class _FastState(msgspec.Struct, tag_field="type", tag="state", forbid_unknown_fields=True):
    v: Literal[1]
    uav_id: _UavId
    position_m: _Vec3
    heading_rad: Annotated[float, msgspec.Meta(ge=-1.0e3, le=1.0e3)]
    turn_rate_rad_s: Annotated[float, msgspec.Meta(ge=-10.0, le=10.0)]
    speed_m_s: Annotated[float, msgspec.Meta(ge=0.0, le=1.0e3)]
    mode: str
    seq: _Seq
    stamp_s: _Stamp


_Count = Annotated[int, msgspec.Meta(ge=0, le=_MAX_INT)]
# The names' characters are checked in _from_fast: one str.translate over all of them
# costs 3 us where msgspec's per-key pattern cost 100 (60 counters).
_CounterName = Annotated[str, msgspec.Meta(min_length=1, max_length=MAX_COUNTER_NAME)]
_NOT_NAME_CHARS = str.maketrans("", "", "abcdefghijklmnopqrstuvwxyz0123456789_")


class _FastDiag(msgspec.Struct, tag_field="type", tag="diag", forbid_unknown_fields=True):
    v: Literal[1]
    uav_id: _UavId
    tick: _Count
    link: Literal[LINK_STATES]  # type: ignore[valid-type]
    peers_used: Annotated[tuple[_UavId, ...], msgspec.Meta(max_length=255)]
    plan_seq: _Count
    counters: Annotated[dict[_CounterName, _Count], msgspec.Meta(max_length=MAX_COUNTERS)]
    final: bool
    seq: _Seq
    stamp_s: _Stamp


# Always the tagged union: decoding into one tagged struct alone would not require the tag.
_FAST_DECODER = msgspec.json.Decoder(_FastGps | _FastTruth | _FastPlan | _FastState | _FastDiag,
                                     strict=True)


def _from_fast(m) -> Message | None:
    """The message of a msgspec-decoded struct; None if a check msgspec cannot express
    fails (the reference decoder then gives the error)."""
    if isinstance(m, _FastGps):
        if not _id_ok(m.id):
            return None
        return GroundFix(m.id, m.lat_deg, m.lon_deg, m.alt_m, m.accuracy_m, m.seq, m.stamp_s)
    if isinstance(m, _FastPlan):
        times = m.times_s
        if len(m.positions_m) != len(times) or \
                any(b <= a for a, b in zip(times, times[1:], strict=False)):
            return None
        return Plan(m.uav_id, times, m.positions_m, m.commands_rad_s, m.cost, m.metric, m.beta,
                    m.seq, m.stamp_s)
    if isinstance(m, _FastState):
        return UavState(m.uav_id, m.position_m, m.heading_rad, m.turn_rate_rad_s, m.speed_m_s,
                        m.mode, m.seq, m.stamp_s)
    if isinstance(m, _FastDiag):
        if len(set(m.peers_used)) != len(m.peers_used) or \
                any(name not in m.counters for name in REQUIRED_COUNTERS) or \
                "".join(m.counters).translate(_NOT_NAME_CHARS):
            return None
        return CompanionReport(m.uav_id, m.tick, m.link, m.peers_used, m.plan_seq, m.counters,
                               m.final, m.seq, m.stamp_s)
    if not _id_ok(m.id):
        return None
    return TruthSample(m.id, m.position_m, m.seq, m.stamp_s)


def _decode_fast(data, cls: type | None = None) -> Message | None:
    """The message if the typed decoder accepts ``data`` (as a ``cls``), else None."""
    if not isinstance(data, (bytes, bytearray, memoryview)) or len(data) > MAX_PAYLOAD_BYTES:
        return None
    try:
        msg = _from_fast(_FAST_DECODER.decode(data))
    except (msgspec.DecodeError, UnicodeError):  # ValidationError is a DecodeError
        return None
    return msg if cls is None or isinstance(msg, cls) else None


def decode(data: bytes | bytearray | memoryview | str) -> Message:
    """Validate one payload strictly. Raises MessageError naming the bad field."""
    msg = _decode_fast(data)
    return msg if msg is not None else decode_reference(data)


def decode_as(cls: type[M], data: bytes | bytearray | memoryview | str) -> M:
    """Decode and check the payload is a ``cls`` (e.g. a GroundFix on a gps key)."""
    msg = _decode_fast(data, cls)
    if msg is not None:
        return msg
    msg = decode_reference(data)
    if not isinstance(msg, cls):
        raise MessageError("type", f"expected {cls.TYPE!r}, got {msg.TYPE!r}")
    return msg
