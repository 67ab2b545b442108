"""The JSON Schema files and the strict decoder state one contract: on every payload of a
corpus (valid ones, hand-made edge cases at and past every bound, the hardening fuzz
corpus, and random mutations) both accept or both reject.

The schema side (`tests.protocol.schema_check`) never calls the decoder; the decoder
side is `protocol.messages.decode`, whose only allowed refusal is `MessageError`.
"""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from jsonschema import Draft202012Validator

from protocol.errors import MessageError
from protocol.messages import (
    MAX_COUNTERS,
    MAX_PAYLOAD_BYTES,
    REQUIRED_COUNTERS,
    CompanionReport,
    GroundFix,
    Plan,
    TruthSample,
    UavState,
    decode,
    encode,
)
from protocol.scenario import Origin
from protocol.schemas import PAYLOAD_SCHEMA, SCHEMA_FILES, load, load_all
from tests.hardening.fuzz_inputs import Fuzzer
from tests.protocol.schema_check import MAX_BYTES, schema_accepts, schema_errors, strict_validator

ROOT = Path(__file__).resolve().parents[2]
T = 1_767_225_600.0


def decoder_accepts(payload: bytes) -> bool:
    try:
        decode(payload)
    except MessageError:
        return False
    return True


def assert_agree(payload: bytes) -> None:
    dec = decoder_accepts(payload)
    errors = schema_errors(payload)
    assert dec == (not errors), (
        f"decoder {'accepts' if dec else 'rejects'}, schema "
        f"{'rejects: ' + '; '.join(errors)[:300] if errors else 'accepts'}: {payload[:300]!r}")


def text(obj: object) -> bytes:
    return json.dumps(obj, separators=(",", ":")).encode()


# -- valid payloads ---------------------------------------------------------------------
FIX = GroundFix("g1", 52.0116, 4.3571, 43.2, 2.5, 17, T)
TRUTH = TruthSample("g1", (120.5, -40.25, 0.0), 240, T)
PLAN = Plan(2, (T + 1.0, T + 1.5, T + 6.0), ((10.0, 20.0, 100.0), (20.0, 20.0, 100.0),
                                              (110.0, 20.0, 100.0)),
            (0.0, 0.1), 12.5, "mgmc", 2, 8, T)
STATE = UavState(2, (10.0, 20.0, 100.0), 1.5708, -0.05, 20.0, "GUIDED", 41, T)
DIAG = CompanionReport(2, 41, "engaged", (1, 3), 40,
                       {"fixes_received": 492, "ticks": 42, "plans_made": 41,
                        "plan_conflicts": 0, "plans_substituted": 1,
                        "shed_fix_known_superseded": 3}, False, 42, T)
VALID = {"gps": FIX, "truth": TRUTH, "plan": PLAN, "state": STATE, "diag": DIAG}


def valid_obj(kind: str) -> dict:
    return json.loads(encode(VALID[kind]))


def test_max_bytes_is_the_decoders():
    assert MAX_BYTES == MAX_PAYLOAD_BYTES


def test_schemas_are_valid_draft_2020_12_and_examples_are_valid_payloads():
    schemas = load_all()
    assert len(schemas) == 7
    for schema in schemas.values():
        Draft202012Validator.check_schema(schema)
    for kind, name in SCHEMA_FILES.items():
        examples = load(name)["examples"]
        assert examples
        for example in examples:
            payload = text(example)
            assert decode(payload).TYPE == kind
            assert schema_accepts(payload)
            strict_validator(name).validate(example)


def test_each_message_schema_rejects_the_other_kinds():
    for kind, name in SCHEMA_FILES.items():
        v = strict_validator(name)
        for other, msg in VALID.items():
            assert v.is_valid(json.loads(encode(msg))) == (other == kind)


# -- hand-made edge cases ---------------------------------------------------------------
def edge_cases() -> list[tuple[str, bytes]]:
    cases: list[tuple[str, bytes]] = []

    def add(name: str, kind: str, **changes):
        cases.append((name, text({**valid_obj(kind), **changes})))

    for kind in VALID:
        obj = valid_obj(kind)
        cases.append((f"{kind} valid", text(obj)))
        cases.append((f"{kind} pretty", json.dumps(obj, indent=2).encode()))
        for name in obj:
            cases.append((f"{kind} missing {name}", text({k: v for k, v in obj.items()
                                                         if k != name})))
        add(f"{kind} unknown field", kind, extra=1)
        add(f"{kind} null field", kind, seq=None)
        for v in (1.0, 1e0, 2, 0, True, "1", None):
            add(f"{kind} v={v!r}", kind, v=v)
        for seq in (0, 2**63 - 1, 2**63, -1, 3.0, 3.5, True, "3"):
            add(f"{kind} seq={seq!r}", kind, seq=seq)
        for stamp in (0, 0.0, 1e11, 1e11 + 1, -1e-9, T, int(T)):
            add(f"{kind} stamp={stamp!r}", kind, stamp_s=stamp)
        add(f"{kind} type unknown", kind, type="gpsx")
    for gid in ("g", "a" * 64, "a" * 65, "", "g/1", "g*", "g$", "g?", "g#", "g 1", "g\t1",
                "g\n", "voertuig-é", "\u00e9" * 64, "\u00e9" * 65, "g.1_2-3"):
        add(f"gps id={gid!r}", "gps", id=gid)
        add(f"truth id={gid!r}", "truth", id=gid)
    for field, lo, hi in (("lat_deg", -90, 90), ("lon_deg", -180, 180), ("alt_m", -1e4, 1e5),
                          ("accuracy_m", 0, 1e4)):
        for value in (lo, hi, lo - 1e-9, hi + 1e-9, 1e400, -1e400, 5):
            add(f"gps {field}={value!r}", "gps", **{field: value})
    add("gps accuracy tiny", "gps", accuracy_m=5e-324)
    for uav in (1, 255, 0, 256, 2.0, "2"):
        add(f"plan uav_id={uav!r}", "plan", uav_id=uav)
        add(f"state uav_id={uav!r}", "state", uav_id=uav)
    for pos in ([0, 0, 0], [1e6, -1e6, 0], [1e6 + 1, 0, 0], [0, 0], [0, 0, 0, 0],
                [0, "0", 0], [0, None, 0], [[0], 0, 0]):
        add(f"truth position={pos!r}", "truth", position_m=pos)
        add(f"state position={pos!r}", "state", position_m=pos)
    for field, lo, hi in (("heading_rad", -1e3, 1e3), ("turn_rate_rad_s", -10, 10),
                          ("speed_m_s", 0, 1e3)):
        for value in (lo, hi, lo - 1e-6, hi + 1e-6):
            add(f"state {field}={value!r}", "state", **{field: value})
    for mode in ("", "GUIDED", "x" * 1000, 3):
        add(f"state mode={mode!r}", "state", mode=mode)
    plan = valid_obj("plan")
    t0 = plan["times_s"]
    p0 = plan["positions_m"]
    for times, positions in (
            ([T], [p0[0]]), ([], []), (t0, p0[:2]), (t0[:2], p0), ([t0[0], t0[0], t0[2]], p0),
            ([t0[1], t0[0], t0[2]], p0), ([T + 0.1 * i for i in range(256)], [p0[0]] * 256),
            ([T + 0.1 * i for i in range(257)], [p0[0]] * 257), ([0, 1e11, 1e11], p0),
            ([-1, 0, 1], p0), ([T, T + 1, "x"], p0), (t0, [p0[0], p0[1], [1e6 + 1, 0, 0]]),
            (t0, [p0[0], p0[1], [0, 0]])):
        add(f"plan times={len(times)} positions={len(positions)}", "plan", times_s=times,
            positions_m=positions)
    for commands in ([], [10, -10], [10.5], [0.0] * 256, [0.0] * 257, ["0"]):
        add(f"plan commands x{len(commands)}", "plan", commands_rad_s=commands)
    for cost in (0, 1e308, 1.7976931348623157e308, 1e400, -1e-9, True):
        add(f"plan cost={cost!r}", "plan", cost=cost)
    for metric in ("gmc", "wcc", "mgmc", "GMC", "", 1):
        add(f"plan metric={metric!r}", "plan", metric=metric)
    for beta in (0, 1_000_000, 1_000_001, -1, 2.0):
        add(f"plan beta={beta!r}", "plan", beta=beta)
    for name in ("tick", "plan_seq"):
        for value in (0, 2**63 - 1, 2**63, -1, 3.0, True, "3", None):
            add(f"diag {name}={value!r}", "diag", **{name: value})
    for link in ("waiting", "engaging", "engaged", "yielded", "lost", "Engaged", "", 1, None):
        add(f"diag link={link!r}", "diag", link=link)
    for peers in ([], [1], [255, 1], [1, 1], [0], [256], [1.0], ["1"], [True], [[1]],
                  list(range(1, 256)), list(range(1, 256)) + [1], None, 1):
        add(f"diag peers={str(peers)[:20]}", "diag", peers_used=peers)
    counters = valid_obj("diag")["counters"]
    for name in REQUIRED_COUNTERS:
        add(f"diag counters without {name}", "diag",
            counters={k: v for k, v in counters.items() if k != name})
    for name in ("a", "a" * 64, "a" * 65, "", "A", "a-b", "a b", "a\n", "\na", "é",
                 "shed_plan_other_keys", "0_x"):
        add(f"diag counter name={name!r}", "diag", counters={**counters, name: 1})
    for value in (0, 2**63 - 1, 2**63, -1, 1.0, 1.5, True, "1", None, [1], {}):
        add(f"diag counter value={value!r}", "diag", counters={**counters, "ticks": value})
    for n in (MAX_COUNTERS - len(counters), MAX_COUNTERS - len(counters) + 1):
        extra = {f"c{i}": i for i in range(n)}
        add(f"diag {len(counters) + n} counters", "diag", counters={**counters, **extra})
    for value in ([], None, 1, "x"):
        add(f"diag counters={value!r}", "diag", counters=value)
    for value in (True, False, 0, 1, "true", None):
        add(f"diag final={value!r}", "diag", final=value)

    good = text(valid_obj("gps"))
    raw = [
        ("empty", b""), ("bare array", b"[]"), ("null", b"null"), ("number", b"42"),
        ("string", b'"gps"'), ("empty object", b"{}"),
        ("NaN token", good.replace(b'"alt_m":43.2', b'"alt_m":NaN')),
        ("Infinity token", good.replace(b'"alt_m":43.2', b'"alt_m":Infinity')),
        ("overflowing literal", good.replace(b'"alt_m":43.2', b'"alt_m":1e999')),
        ("BOM", b"\xef\xbb\xbf" + good),
        ("latin-1", good.replace(b'"g1"', b'"g\xe91"')),
        ("truncated", good[:-1]), ("trailing garbage", good + b"x"),
        ("trailing whitespace", good + b" \n"), ("leading whitespace", b"\t " + good),
        ("duplicate key, last valid", good[:-1] + b',"seq":18}'),
        ("duplicate key, last invalid", good[:-1] + b',"seq":-1}'),
        ("escaped id", good.replace(b'"g1"', b'"g\\u0031"')),
        ("escaped slash id", good.replace(b'"g1"', b'"g\\/1"')),
        ("deep", b"[" * 5000 + b"]" * 5000),
        ("at the size limit", good[:-1] + b" " * (MAX_BYTES - len(good)) + b"}"),
        ("over the size limit", good[:-1] + b" " * (MAX_BYTES - len(good) + 1) + b"}"),
    ]
    return cases + raw


EDGE_CASES = edge_cases()


@pytest.mark.parametrize("payload", [p for _, p in EDGE_CASES],
                         ids=[n for n, _ in EDGE_CASES])
def test_edge_cases_agree(payload):
    assert_agree(payload)


def test_the_edge_cases_hold_both_verdicts():
    verdicts = [decoder_accepts(p) for _, p in EDGE_CASES]
    assert sum(verdicts) > 100 and len(verdicts) - sum(verdicts) > 100


def test_size_limit_edges_are_what_they_claim():
    at = dict(EDGE_CASES)["at the size limit"]
    over = dict(EDGE_CASES)["over the size limit"]
    assert len(at) == MAX_BYTES and len(over) == MAX_BYTES + 1
    assert decoder_accepts(at) and not decoder_accepts(over)


def test_integer_literal_beyond_float_range():
    # float(10**400) overflows: the decoder names the field instead of raising it.
    payload = text({**valid_obj("gps"), "lat_deg": 10**400})
    assert not schema_accepts(payload)
    assert not decoder_accepts(payload)


# -- the hardening fuzz corpus ----------------------------------------------------------
def fuzz_corpus(n_per_key: int, seed: int) -> list[tuple[str, bytes]]:
    fuzz = Fuzzer(np.random.default_rng(seed), fleet="default", origin=Origin(52.0, 4.37),
                  vehicles=("g1", "g2", "g3"), peer_id=2, fleet_ids=(1, 2, 3), own_id=1)
    sent_fix: list = []
    sent_plan: list = []
    items = []
    for k in range(n_per_key):
        now = T + k
        gps = fuzz.gps(now, sent_fix)
        plan = fuzz.plan(now, sent_plan)
        items += [(gps.category, gps.payload), (plan.category, plan.payload)]
        sent_fix.append(("k", text(fuzz._fix_obj(now))))
        sent_plan.append(("k", text(fuzz._plan_obj(now))))
    items.append(("huge", fuzz.huge("gps", T).payload))
    items.append(("huge", fuzz.huge("plan", T).payload))
    return items


def test_fuzz_corpus_agrees():
    corpus = fuzz_corpus(600, seed=18)
    categories = {c for c, _ in corpus}
    assert {"random_bytes", "nonfinite", "absurd", "deep", "giant", "replay", "misdated",
            "foreign", "wildcard", "huge"} <= categories
    accepted = 0
    for _, payload in corpus:
        assert_agree(payload)
        accepted += decoder_accepts(payload)
    assert 0 < accepted < len(corpus)


# -- random mutations -------------------------------------------------------------------
def _values():
    scalars = st.one_of(
        st.none(), st.booleans(), st.integers(-2**64, 2**64),
        st.floats(allow_nan=False, allow_infinity=False),
        st.sampled_from([0, 1, -1, 90, 90.0000001, -180, 255, 256, 1e4, 1e5, 1e6, 1e11,
                         1e6 + 1, 10.0, -10.0, 10.0001, 1.5, 2**63 - 1, 2**63, 5e-324]),
        st.text(max_size=70), st.sampled_from(["gps", "plan", "truth", "state", "diag",
                                               "mgmc", "engaged", "g/1", "a" * 64, "a" * 65]))
    return st.recursive(scalars, lambda inner: st.lists(inner, max_size=5), max_leaves=12)


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kind=st.sampled_from(sorted(VALID)), data=st.data())
def test_mutated_payloads_agree(kind, data):
    obj = valid_obj(kind)
    name = data.draw(st.sampled_from(sorted(obj) + ["extra"]))
    action = data.draw(st.sampled_from(["replace", "delete", "element"]))
    if action == "delete":
        obj.pop(name, None)
    elif action == "element" and isinstance(obj.get(name), list) and obj[name]:
        items = list(obj[name])
        i = data.draw(st.integers(0, len(items) - 1))
        items[i] = data.draw(_values())
        obj[name] = items
    elif action == "element" and isinstance(obj.get(name), dict):
        entries = dict(obj[name])  # the report's counters: change, add or drop one
        key = data.draw(st.sampled_from(sorted(entries)) | st.text(max_size=66))
        if data.draw(st.booleans()):
            entries[key] = data.draw(_values())
        else:
            entries.pop(key, None)
        obj[name] = entries
    else:
        obj[name] = data.draw(_values())
    assert_agree(text(obj))


@settings(max_examples=300, deadline=None)
@given(seq=st.integers(0, 2**63 - 1), stamp=st.floats(0, 1e11),
       lat=st.floats(-90, 90), lon=st.floats(-180, 180), alt=st.floats(-1e4, 1e5),
       acc=st.floats(1e-6, 1e4), gid=st.text(st.characters(blacklist_characters="/*$?# "),
                                             min_size=1, max_size=64))
def test_every_encodable_fix_validates(seq, stamp, lat, lon, alt, acc, gid):
    payload = encode(GroundFix(gid, lat, lon, alt, acc, seq, stamp))
    assert schema_accepts(payload), schema_errors(payload)


# -- shipped in the package -------------------------------------------------------------
@pytest.mark.system
def test_wheel_ships_the_schemas(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps",
                    "--wheel-dir", str(tmp_path), str(ROOT)], check=True, timeout=240,
                   capture_output=True)
    (wheel,) = tmp_path.glob("relay_uav-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for name in (*SCHEMA_FILES.values(), PAYLOAD_SCHEMA, "common.schema.json", "__init__.py"):
        assert f"protocol/schemas/{name}" in names
