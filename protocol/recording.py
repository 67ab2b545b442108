"""The flight record: the MCAP channels `relay-companion --record` writes, and their JSON.

A flight record holds what one companion's core consumed, in the order it consumed it,
each with the time it was given (UNIX seconds, ``t_s``), and what came out of it. Every
message is a JSON object (MCAP message encoding ``json``) described by the JSON Schema
of its channel (schema encoding ``jsonschema``), and carries ``seq``: its place in the
one order of the record (0 is the meta message, then 1, 2, ... with no gap unless the
recorder had to drop; the MCAP message's ``sequence`` is the same number, mod 2^32).

    /relay/meta              the configuration, the scenario (with the files it names)
    /relay/in/zenoh          a Zenoh sample handed to the core: a fix, a plan, a state
    /relay/in/liveliness     a peer's liveliness token appeared or was withdrawn
    /relay/in/mavlink        a MAVLink frame from the autopilot, as received
    /relay/cycle/poll        the core polled (its time-driven work)
    /relay/cycle/tick        a control tick began
    /relay/cycle/prepare     the inputs of the next plan were frozen; the planner's RNG
    /relay/cycle/accept      a finished plan was handed to the core
    /relay/cycle/missed      ticks skipped after a stall
    /relay/out/command       the turn command of a tick (or why there was none)
    /relay/out/mavlink       a MAVLink frame sent to the autopilot, as sent
    /relay/out/zenoh         a payload published: plans, states, diagnostics

The ``in`` and ``cycle`` channels are the replay's inputs (`INPUT_TOPICS`); the ``out``
channels are what it compares with. Bytes are stored exactly: a field ``X`` of bytes is
a string with ``X_encoding`` beside it, ``utf-8`` (the text itself, so that JSON
payloads stay readable and compress well) or ``base64``. `encode_record` and
`decode_record` are the two directions; `record_bytes` reads a bytes field back.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass

import msgspec

__all__ = ["FORMAT", "VERSION", "Channel", "CHANNELS", "INPUT_TOPICS", "OUTPUT_TOPICS",
           "META", "ZENOH_IN", "LIVELINESS_IN", "MAVLINK_IN", "POLL", "TICK", "PREPARE",
           "ACCEPT", "MISSED", "COMMAND_OUT", "MAVLINK_OUT", "ZENOH_OUT", "schema_json",
           "encode_record", "decode_record", "record_bytes"]

FORMAT = "relay-flight-record"
VERSION = 1

META = "/relay/meta"
ZENOH_IN = "/relay/in/zenoh"
LIVELINESS_IN = "/relay/in/liveliness"
MAVLINK_IN = "/relay/in/mavlink"
POLL = "/relay/cycle/poll"
TICK = "/relay/cycle/tick"
PREPARE = "/relay/cycle/prepare"
ACCEPT = "/relay/cycle/accept"
MISSED = "/relay/cycle/missed"
COMMAND_OUT = "/relay/out/command"
MAVLINK_OUT = "/relay/out/mavlink"
ZENOH_OUT = "/relay/out/zenoh"


@dataclass(frozen=True)
class Channel:
    """One MCAP channel: its topic, its schema's name, and the schema's properties."""

    topic: str
    schema_name: str
    description: str
    properties: dict
    required: tuple[str, ...]

    @property
    def schema(self) -> dict:
        """The channel's JSON Schema (draft 2020-12)."""
        props = {"seq": {"type": "integer", "minimum": 0,
                         "description": "place in the record's one order"},
                 "t_s": {"type": "number",
                         "description": "UNIX seconds: the time the core was given"},
                 **self.properties}
        return {"$schema": "https://json-schema.org/draft/2020-12/schema",
                "title": self.schema_name, "description": self.description,
                "type": "object", "properties": props,
                "required": ["seq", "t_s", *self.required]}


def _bytes(what: str) -> dict:
    return {f"{what}": {"type": ["string", "null"], "description": f"the {what}'s bytes, "
                        f"encoded as {what}_encoding says"},
            f"{what}_encoding": {"enum": ["utf-8", "base64"]}}


_NUM = {"type": "number"}
_NUM_OR_NULL = {"type": ["number", "null"]}
_STR = {"type": "string"}
_INT = {"type": "integer"}
_OUTCOME = {
    "type": "object",
    "description": "the planner's answer (error: the text of its exception)",
    "properties": {"error": _STR, "planner": _STR, "stop_reason": _STR, "evaluations": _INT,
                   "cost": _NUM_OR_NULL, "beta": _INT, "wall_time_s": _NUM, "safety": _STR,
                   "command_rad_s": _NUM,
                   "commands_rad_s": {"type": "array", "items": _NUM}},
}

CHANNELS: dict[str, Channel] = {c.topic: c for c in (
    Channel(META, "relay.FlightRecordMeta",
            "What the record needs to stand alone: the core's policy, the daemon's "
            "settings, the scenario and the files it names, the core's start time.",
            {"format": {"const": FORMAT}, "version": {"const": VERSION},
             "uav_id": _INT, "start_s": _NUM, "period_s": _NUM, "planner": _STR,
             "rng_seed": _INT, "policy": {"type": "object"}, "daemon": {"type": "object"},
             "scenario": {"type": "object", "description": "scenario format v1"},
             "files": {"type": "object", "description": "file name -> base64 bytes",
                       "additionalProperties": _STR},
             "software": {"type": "object"}},
            ("format", "version", "uav_id", "start_s", "policy", "scenario", "files")),
    Channel(ZENOH_IN, "relay.ZenohInput",
            "A sample the core took from its inbox, with the time it arrived.",
            {"kind": {"enum": ["fix", "plan", "state"]}, "key": _STR, **_bytes("payload"),
             "oversized_bytes": {"type": ["integer", "null"],
                                 "description": "a sample too large to copy: its size"},
             "limit_bytes": {"type": ["integer", "null"]}},
            ("kind", "key", "payload")),
    Channel(LIVELINESS_IN, "relay.LivelinessInput",
            "A peer's liveliness token appeared (alive) or was withdrawn.",
            {"key": _STR, "alive": {"type": "boolean"}}, ("key", "alive")),
    Channel(MAVLINK_IN, "relay.MavlinkInput",
            "A MAVLink frame the link accepted and handed to the core.",
            {"msg": _STR, **_bytes("frame")}, ("msg", "frame")),
    Channel(POLL, "relay.Poll", "The core's time-driven work ran (CompanionCore.poll).",
            {}, ()),
    Channel(TICK, "relay.Tick", "A control tick began at t_s (ControlCycle.tick).",
            {}, ()),
    Channel(PREPARE, "relay.Prepare",
            "The inputs of the plan for plan_for_s were frozen at t_s; rng_state is the "
            "planner generator's state just before (numpy bit_generator.state as JSON).",
            {"plan_for_s": _NUM, "rng_state": _STR}, ("plan_for_s", "rng_state")),
    Channel(ACCEPT, "relay.Accept",
            "A finished plan was handed to the core at t_s (CompanionCore.accept_plan).",
            {"plan_for_s": _NUM, "outcome": _OUTCOME}, ("plan_for_s", "outcome")),
    Channel(MISSED, "relay.Missed", "Ticks skipped after a stall.", {"ticks": _INT},
            ("ticks",)),
    Channel(COMMAND_OUT, "relay.Command",
            "The turn command of the tick at t_s, its source (plan, fallback, hold, "
            "withheld, none) and the tick the plan behind it was made for.",
            {"command_rad_s": _NUM_OR_NULL, "source": _STR, "link": _STR,
             "plan_for_s": _NUM_OR_NULL}, ("command_rad_s", "source")),
    Channel(MAVLINK_OUT, "relay.MavlinkOutput",
            "A MAVLink frame the core asked to send, as the link packed it (ok: sent).",
            {"msg": _STR, **_bytes("frame"), "ok": {"type": "boolean"}}, ("msg", "frame")),
    Channel(ZENOH_OUT, "relay.ZenohOutput", "A payload published on the bus (ok: sent).",
            {"key": _STR, **_bytes("payload"), "ok": {"type": "boolean"}},
            ("key", "payload")),
)}

INPUT_TOPICS = frozenset({ZENOH_IN, LIVELINESS_IN, MAVLINK_IN, POLL, TICK, PREPARE, ACCEPT,
                          MISSED})
OUTPUT_TOPICS = frozenset({COMMAND_OUT, MAVLINK_OUT, ZENOH_OUT})

_ENCODER = msgspec.json.Encoder()
_DECODER = msgspec.json.Decoder()


def schema_json(topic: str) -> bytes:
    """The JSON Schema of ``topic``'s channel, as written into the MCAP file."""
    return _ENCODER.encode(CHANNELS[topic].schema)


def encode_record(seq: int, t_s: float, fields: dict) -> bytes:
    """One message: ``seq``, ``t_s`` and ``fields``, bytes values stored exactly."""
    out: dict = {"seq": int(seq), "t_s": float(t_s)}
    for name, value in fields.items():
        if isinstance(value, bytes | bytearray | memoryview):
            data = bytes(value)
            try:
                out[name], out[f"{name}_encoding"] = data.decode("utf-8"), "utf-8"
            except UnicodeDecodeError:
                out[name] = base64.b64encode(data).decode("ascii")
                out[f"{name}_encoding"] = "base64"
        else:
            out[name] = value
    return _ENCODER.encode(out)


def decode_record(data: bytes) -> dict:
    """The JSON object of one message (`msgspec.DecodeError` if it is not JSON)."""
    return _DECODER.decode(data)


def record_bytes(record: dict, name: str) -> bytes | None:
    """The bytes of field ``name`` of a decoded message (None if it holds none)."""
    text = record.get(name)
    if text is None:
        return None
    if record.get(f"{name}_encoding") == "base64":
        return base64.b64decode(text, validate=True)
    return text.encode("utf-8")
