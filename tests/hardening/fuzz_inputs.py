"""Hostile and broken Zenoh inputs for the companion, each with the counter that must count it.

A `Fuzzer` draws one bad input at a time for each key the companion subscribes to:

    gps     relay/v1/<fleet>/ground/*/gps     -> fixes_invalid | fixes_replayed | fixes_misdated
    plan    relay/v1/<fleet>/uav/*/plan       -> plans_invalid | plans_replayed | plans_misdated
                                                 | plans_foreign
    alive   relay/v1/<fleet>/alive/uav/*      -> liveliness_invalid (twice: appear, disappear)
                                                 or nothing (a scenario UAV that is not flying)

The categories: random bytes, truncated JSON, invalid UTF-8, the wrong schema (a plan on a
gps key, a bare array), wrong types, missing and unknown fields, raw NaN / Infinity tokens
and numbers that overflow to infinity (1e400), absurd values (lat 1000, positions 1e12 m,
non-increasing times), payloads over 64 KiB, deeply nested JSON, ids and keys with
wildcards, ids that do not match their key, replays of genuine inputs (exact copies, and
old sequence numbers with altered content), stamps far from now, UAV ids outside the
scenario. `huge` makes a ~10 MiB payload.

Every draw is checked against the decoder (`protocol.messages.decode`): a payload said to
be malformed must fail to decode, and one said to be a replay, misdated or foreign must
decode; so the expected counter is known by construction, not by running the companion.
Randomness comes only from the generator passed in.
"""

from __future__ import annotations

import json
from dataclasses import KW_ONLY, dataclass, field

import numpy as np

from protocol import keys
from protocol.errors import MessageError
from protocol.geodesy import enu_from_geodetic, geodetic_from_enu
from protocol.messages import (
    MAX_COORD_M,
    MAX_PAYLOAD_BYTES,
    GroundFix,
    Plan,
    UavState,
    decode,
    encode,
)
from protocol.scenario import Origin

__all__ = ["FuzzItem", "Fuzzer", "good_fix", "good_plan", "GPS_COUNTERS", "PLAN_COUNTERS",
           "REPLAY_FIX_AGE_S", "REPLAY_PLAN_AGE_S"]

GPS_COUNTERS = ("fixes_invalid", "fixes_replayed", "fixes_misdated")
# Replays are drawn from genuine inputs at most this old, well inside the companion's
# time windows (the tracker's dead_timeout_s, 30 s; peer_timeout_s, 2 s): older ones
# would be counted misdated.
REPLAY_FIX_AGE_S = 15.0
REPLAY_PLAN_AGE_S = 1.0
PLAN_COUNTERS = ("plans_invalid", "plans_replayed", "plans_misdated", "plans_foreign")

_WRONG_VALUES = ("x", "", [1.0], {"a": 1}, True, False, None, [])
_NONFINITE = ("NaN", "Infinity", "-Infinity", "1e400", "-1e400", "1e999", "-2e308")


@dataclass(frozen=True)
class FuzzItem:
    key: str
    payload: bytes
    counter: str  # the companion counter that must count it
    category: str


def good_fix(fleet: str, origin: Origin, vehicle_id: str, e_m: float, n_m: float,
             stamp_s: float, seq: int, accuracy_m: float = 3.0) -> tuple[str, bytes]:
    lat, lon, alt = geodetic_from_enu(e_m, n_m, 0.0, origin)
    fix = GroundFix(vehicle_id, float(lat), float(lon), float(alt), accuracy_m, seq, stamp_s)
    return keys.ground_gps(fleet, vehicle_id), encode(fix)


def good_plan(fleet: str, uav_id: int, start_m: tuple[float, float, float], stamp_s: float,
              seq: int, speed_m_s: float = 20.0) -> tuple[str, bytes]:
    """A straight, level plan from ``stamp_s`` + 0.5 s over a 20 s horizon."""
    times = stamp_s + 0.5 + np.array([0.0, 0.5, 5.0, 10.0, 15.0, 20.0])
    x0, y0, z0 = start_m
    pos = tuple((float(x0 + speed_m_s * (t - stamp_s)), float(y0), float(z0)) for t in times)
    plan = Plan(uav_id, tuple(float(t) for t in times), pos, (0.0,) * (len(times) - 1), 123.0,
                "mgmc", 2, seq, stamp_s)
    return keys.uav_plan(fleet, uav_id), encode(plan)


def _text(obj: object) -> bytes:
    return json.dumps(obj, separators=(",", ":")).encode()


@dataclass(eq=False)
class Fuzzer:
    """Draws bad inputs (module docstring) from ``rng``."""

    rng: np.random.Generator
    _: KW_ONLY
    fleet: str
    origin: Origin
    vehicles: tuple[str, ...]
    peer_id: int
    fleet_ids: tuple[int, ...]
    own_id: int
    _n: int = field(default=0, init=False, repr=False)

    def __post_init__(self) -> None:
        self.silent_ids = tuple(i for i in self.fleet_ids if i not in (self.own_id, self.peer_id))

    # -- helpers --------------------------------------------------------------------
    def _pick(self, seq):
        return seq[int(self.rng.integers(len(seq)))]

    def _fix_obj(self, now_s: float) -> dict:
        gid = self._pick(self.vehicles)
        e, n = (float(v) for v in self.rng.uniform(-500.0, 500.0, 2))
        _, payload = good_fix(self.fleet, self.origin, gid, e, n, now_s,
                              int(self.rng.integers(0, 1000)))
        return json.loads(payload)

    def _plan_obj(self, now_s: float, uav_id: int | None = None) -> dict:
        uav = self.peer_id if uav_id is None else uav_id
        _, payload = good_plan(self.fleet, uav, (0.0, 0.0, 100.0), now_s,
                               int(self.rng.integers(0, 1000)))
        return json.loads(payload)

    def _check(self, item: FuzzItem) -> FuzzItem:
        malformed = item.counter.endswith("_invalid")
        try:
            decode(item.payload)
        except MessageError:
            if not malformed:
                raise AssertionError(f"{item.category}: meant to decode, but does not") from None
            return item
        if malformed and not self._bad_key_or_id(item):
            raise AssertionError(f"{item.category}: meant to be malformed, but decodes: "
                                 f"{item.payload[:200]!r}")
        return item

    def _bad_key_or_id(self, item: FuzzItem) -> bool:
        """A payload that decodes is still invalid on a key it does not match."""
        msg = decode(item.payload)
        try:
            _, kind, key_id = keys.parse_key(item.key)
        except MessageError:
            return True
        if item.counter == "fixes_invalid":
            if kind != "gps" or not isinstance(msg, GroundFix) or msg.id != key_id:
                return True
            return self._far_away(msg)
        return kind != "plan" or not isinstance(msg, Plan) or str(msg.uav_id) != key_id

    def _far_away(self, fix: GroundFix) -> bool:
        enu = enu_from_geodetic(fix.lat_deg, fix.lon_deg, fix.alt_m, self.origin)
        return max(abs(float(c)) for c in enu) > MAX_COORD_M

    def _common(self, obj: dict, kind: str) -> tuple[str, bytes]:
        """One of the categories shared by every payload kind: (category, payload)."""
        rng = self.rng
        good = _text(obj)
        if kind == "random_bytes":
            return kind, rng.bytes(int(rng.integers(0, 600)))
        if kind == "truncated":
            return kind, good[:int(rng.integers(0, len(good) - 1))]
        if kind == "utf8":
            cut = int(rng.integers(1, len(good) - 1))
            return kind, good[:cut] + b"\xff\xfe" + good[cut:]
        if kind == "not_an_object":
            return kind, self._pick((b"[]", b"[1,2,3]", b"null", b"true", b"42", b'"gps"',
                                     b"{}", b""))
        if kind == "wrong_type":
            name = self._pick(sorted(obj))
            # A list in place of a list could still be a valid one (a plan's commands).
            values = [v for v in _WRONG_VALUES
                      if not (isinstance(v, list) and isinstance(obj[name], list))]
            return kind, _text({**obj, name: self._pick(values)})
        if kind == "missing_field":
            bad = dict(obj)
            del bad[self._pick(sorted(obj))]
            return kind, _text(bad)
        if kind == "unknown_field":
            return kind, _text({**obj, "extra": 1})
        if kind == "version":
            return kind, _text({**obj, "v": self._pick((0, 2, "1", 1.5, -1))})
        if kind == "nonfinite":
            numeric = [k for k, v in obj.items()
                       if isinstance(v, int | float) and not isinstance(v, bool) and k != "v"]
            name = self._pick(numeric)
            token = self._pick(_NONFINITE)
            text = good.decode().replace(f'"{name}":{json.dumps(obj[name])}',
                                         f'"{name}":{token}', 1)
            return kind, text.encode()
        if kind == "giant":
            n = int(rng.integers(MAX_PAYLOAD_BYTES + 1, 3 * MAX_PAYLOAD_BYTES))
            return kind, _text({**obj, "pad": "x" * n})
        if kind == "deep":
            depth = int(rng.integers(5_000, 10_000))
            if rng.random() < 0.5:
                return kind, b"[" * depth + b"]" * depth
            inner = b'{"a":' * depth + b"1" + b"}" * depth
            return kind, good[:-1] + b',"nested":' + inner + b"}"
        raise ValueError(kind)

    _COMMON = ("random_bytes", "truncated", "utf8", "not_an_object", "wrong_type",
               "missing_field", "unknown_field", "version", "nonfinite", "giant", "deep")

    # -- ground fixes ---------------------------------------------------------------
    _GPS = _COMMON + ("absurd", "other_schema", "wildcard", "mismatch", "bad_id", "far_away",
                      "replay", "misdated")

    def gps(self, now_s: float, sent: list[tuple[str, bytes]]) -> FuzzItem:
        """One bad input on a ground GPS key.

        ``sent``: genuine fixes sent within the last ``REPLAY_FIX_AGE_S`` (a replay of an
        older one would arrive misdated instead).
        """
        rng = self.rng
        kind = self._pick(self._GPS)
        if kind == "replay" and not sent:
            kind = "random_bytes"
        obj = self._fix_obj(now_s)
        key = keys.ground_gps(self.fleet, obj["id"])
        if kind in self._COMMON:
            category, payload = self._common(obj, kind)
            return self._check(FuzzItem(key, payload, "fixes_invalid", category))
        if kind == "absurd":
            name, value = self._pick((
                ("lat_deg", 1000.0), ("lat_deg", -90.5), ("lon_deg", 181.0), ("lon_deg", -1e6),
                ("alt_m", 1e12), ("alt_m", -2e4), ("accuracy_m", 0.0), ("accuracy_m", -3.0),
                ("accuracy_m", 1e12), ("stamp_s", -1.0), ("stamp_s", 1e300), ("seq", -1),
                ("seq", 2**64), ("seq", 1.5), ("lat_deg", 1e12)))
            return self._check(FuzzItem(key, _text({**obj, name: value}), "fixes_invalid", kind))
        if kind == "other_schema":
            other = self._pick(("plan", "state", "truth"))
            if other == "plan":
                payload = _text(self._plan_obj(now_s))
            elif other == "state":
                payload = encode(UavState(2, (0.0, 0.0, 100.0), 0.0, 0.0, 20.0, "GUIDED", 1,
                                          now_s))
            else:
                payload = _text({"v": 1, "type": "truth", "id": obj["id"],
                                 "position_m": [0.0, 0.0, 0.0], "seq": 1, "stamp_s": now_s})
            return self._check(FuzzItem(key, payload, "fixes_invalid", kind))
        if kind == "wildcard":
            if rng.random() < 0.5:
                wkey = self._pick((f"{keys.PREFIX}/{self.fleet}/ground/*/gps",
                                   f"{keys.PREFIX}/{self.fleet}/ground/**",
                                   f"{keys.PREFIX}/{self.fleet}/ground/g$*/gps"))
                return self._check(FuzzItem(wkey, _text(obj), "fixes_invalid", kind))
            bad_id = self._pick(("*", "**", "g$*", "g*"))
            return self._check(FuzzItem(key, _text({**obj, "id": bad_id}), "fixes_invalid",
                                        kind))
        if kind == "mismatch":
            others = [g for g in self.vehicles if g != obj["id"]]
            return self._check(FuzzItem(keys.ground_gps(self.fleet, self._pick(others)),
                                        _text(obj), "fixes_invalid", kind))
        if kind == "bad_id":
            bad_id = self._pick(("", "a" * 65, "g 1", "g#1", "g?1", "g/1"))
            return self._check(FuzzItem(key, _text({**obj, "id": bad_id}), "fixes_invalid",
                                        kind))
        if kind == "far_away":
            lat = float(rng.uniform(-80.0, -20.0))
            lon = float(rng.uniform(-170.0, -100.0))
            return self._check(FuzzItem(key, _text({**obj, "lat_deg": lat, "lon_deg": lon}),
                                        "fixes_invalid", kind))
        if kind == "replay":
            rkey, rpayload = sent[int(rng.integers(len(sent)))]
            if rng.random() < 0.5:  # an old (seq, stamp) with altered content
                old = json.loads(rpayload)
                old["lat_deg"] = float(old["lat_deg"]) + float(rng.uniform(-1e-3, 1e-3))
                rpayload = _text(old)
            return self._check(FuzzItem(rkey, rpayload, "fixes_replayed", kind))
        # misdated: a well-formed fix stamped far from now
        offset = float(rng.choice([-1.0, 1.0]) * 10.0 ** rng.uniform(2.5, 7.0))
        stamp = min(max(now_s + offset, 0.0), 1.0e11)
        return self._check(FuzzItem(key, _text({**obj, "stamp_s": stamp}), "fixes_misdated",
                                    kind))

    # -- peer plans -----------------------------------------------------------------
    _PLAN = _COMMON + ("absurd", "other_schema", "wildcard", "mismatch", "bad_uav", "foreign",
                       "replay", "misdated")

    def plan(self, now_s: float, sent: list[tuple[str, bytes]]) -> FuzzItem:
        """One bad input on a peer-plan key.

        ``sent``: genuine plans sent within the last ``REPLAY_PLAN_AGE_S``.
        """
        rng = self.rng
        kind = self._pick(self._PLAN)
        if kind == "replay" and not sent:
            kind = "random_bytes"
        obj = self._plan_obj(now_s)
        key = keys.uav_plan(self.fleet, self.peer_id)
        if kind in self._COMMON:
            category, payload = self._common(obj, kind)
            return self._check(FuzzItem(key, payload, "plans_invalid", category))
        if kind == "absurd":
            n = len(obj["times_s"])
            choice = int(rng.integers(8))
            bad = dict(obj)
            if choice == 0:
                bad["positions_m"] = [[1e12, 0.0, 100.0]] * n
            elif choice == 1:
                bad["times_s"] = list(reversed(obj["times_s"]))
            elif choice == 2:
                t = [now_s + 0.1 * i for i in range(300)]
                bad.update(times_s=t, positions_m=[[0.0, 0.0, 100.0]] * 300,
                           commands_rad_s=[0.0] * 299)
            elif choice == 3:
                bad["cost"] = -1.0
            elif choice == 4:
                bad["commands_rad_s"] = [100.0] * (n - 1)
            elif choice == 5:
                bad["beta"] = -2
            elif choice == 6:
                bad["metric"] = "xyz"
            else:
                bad["positions_m"] = obj["positions_m"][:-1]
            return self._check(FuzzItem(key, _text(bad), "plans_invalid", kind))
        if kind == "other_schema":
            payload = _text(self._fix_obj(now_s)) if rng.random() < 0.5 else encode(
                UavState(self.peer_id, (0.0, 0.0, 100.0), 0.0, 0.0, 20.0, "GUIDED", 1, now_s))
            return self._check(FuzzItem(key, payload, "plans_invalid", kind))
        if kind == "wildcard":
            wkey = self._pick((f"{keys.PREFIX}/{self.fleet}/uav/*/plan",
                               f"{keys.PREFIX}/{self.fleet}/uav/**",
                               f"{keys.PREFIX}/{self.fleet}/uav/$*/plan"))
            if "$*/" in wkey:
                wkey = f"{keys.PREFIX}/{self.fleet}/uav/2$*/plan"
            return self._check(FuzzItem(wkey, _text(obj), "plans_invalid", kind))
        if kind == "mismatch":
            other = self._pick([i for i in self.fleet_ids if i != self.peer_id])
            return self._check(FuzzItem(keys.uav_plan(self.fleet, other), _text(obj),
                                        "plans_invalid", kind))
        if kind == "bad_uav":
            bad_id = self._pick((0, 256, -1, 1000, "2", 2.5))
            return self._check(FuzzItem(keys.uav_plan(self.fleet, bad_id),
                                        _text({**obj, "uav_id": bad_id}), "plans_invalid",
                                        kind))
        if kind == "foreign":
            uav = int(self._pick([i for i in range(4, 256) if i not in self.fleet_ids]))
            return self._check(FuzzItem(keys.uav_plan(self.fleet, uav),
                                        _text(self._plan_obj(now_s, uav)), "plans_foreign",
                                        kind))
        if kind == "replay":
            rkey, rpayload = sent[int(rng.integers(len(sent)))]
            if rng.random() < 0.5:
                old = json.loads(rpayload)
                old["positions_m"] = [[p[0] + 500.0, p[1], p[2]] for p in old["positions_m"]]
                rpayload = _text(old)
            return self._check(FuzzItem(rkey, rpayload, "plans_replayed", kind))
        # misdated: stamped far from now, or a trajectory far in the past or future
        offset = float(rng.choice([-1.0, 1.0]) * 10.0 ** rng.uniform(1.5, 6.0))
        if rng.random() < 0.5:
            bad = {**obj, "stamp_s": max(now_s + offset, 0.0)}
        else:
            bad = {**obj, "times_s": [max(t + offset, 0.0) + 1e-3 * i
                                      for i, t in enumerate(obj["times_s"])]}
        return self._check(FuzzItem(key, _text(bad), "plans_misdated", kind))

    # -- liveliness -----------------------------------------------------------------
    def token_key(self) -> tuple[str, bool]:
        """A liveliness key to declare and withdraw, and whether it is invalid."""
        rng = self.rng
        self._n += 1
        base = f"{keys.PREFIX}/{self.fleet}/alive/uav"
        r = rng.random()
        if r < 0.05 and self.silent_ids:
            return f"{base}/{self._pick(self.silent_ids)}", False
        if r < 0.35:
            bad = self._pick(("0", "256", "99999", "-1", "01", "2.0", "1e1", "0x2", "+2", "*",
                              "**", "2$*", "uav2"))
            return f"{base}/{bad}", True
        if r < 0.55:
            outside = int(rng.integers(1, 256))
            if outside in self.fleet_ids:
                outside = 200
            return f"{base}/{outside}", True
        alphabet = "abcdefghijklmnopqrstuvwxyz0123456789_-."
        n = int(rng.integers(1, 24))
        chunk = "".join(alphabet[i] for i in rng.integers(0, len(alphabet), n))
        return f"{base}/x{chunk}{self._n}", True

    def huge(self, what: str, now_s: float) -> FuzzItem:
        """A ~10 MiB payload on a gps or plan key."""
        pad = "x" * (10 * 2**20)
        if what == "gps":
            obj = self._fix_obj(now_s)
            return FuzzItem(keys.ground_gps(self.fleet, obj["id"]), _text({**obj, "pad": pad}),
                            "fixes_invalid", "huge")
        obj = self._plan_obj(now_s)
        return FuzzItem(keys.uav_plan(self.fleet, self.peer_id), _text({**obj, "pad": pad}),
                        "plans_invalid", "huge")
