"""Bounds on what a sender can make the companion hold, copy or log.

* Track table: a flood of well-formed fixes from forged vehicle ids fills at most
  max(TrackerParams.max_tracks, the scenario's vehicle count) tracks; the rest are
  refused and counted, the genuine tracks are untouched, and once the forged tracks die
  (dead_timeout_s) their places and their sequence-guard entries are freed.
* Payload size: a sample over the bus's ``max_payload_bytes`` reaches the handler as an
  uncopied `Oversized` record (in-memory and real Zenoh buses alike), which the core
  counts as one invalid input.
* Handler errors: an exception in a handler is counted and logged by the bus, never
  raised into the transport.
* Log volume: a peer's token flapping 1,000 times gives a handful of INFO lines.
"""

from __future__ import annotations

import json
import logging
import socket
import time

import numpy as np
import pytest
import zenoh

from companion.tracking.tracker import TrackerParams
from protocol import keys
from protocol.links.bus import InMemoryNetwork, ZenohBus
from protocol.links.zenoh_config import zenoh_config
from protocol.messages import MAX_PAYLOAD_BYTES, Oversized
from tests.hardening.fuzz_inputs import good_fix, good_plan
from tests.hardening.rig import T0, CoreRig, request_inputs_finite
from tests.processes import free_port

CORE_LOG = "companion.core"


def test_forged_vehicle_ids_cannot_grow_the_track_table_or_the_plan(figures):
    rig = CoreRig(tracker=TrackerParams(max_tracks=16))
    core = rig.core
    origin = core.scenario.origin
    genuine = [g.id for g in core.scenario.ground]
    limit = core.max_tracks
    assert limit == 16
    k = 0
    most = {"plan": 0, "guard": 0, "created": set(), "refused": set()}

    def genuine_period() -> None:
        nonlocal k
        t = T0 + 0.5 * k
        for i, gid in enumerate(genuine):
            status = core.on_fix(*good_fix("default", origin, gid, 100.0 * i, 5.0 * k, t, k),
                                 t)
            assert status in ("created", "accepted")
        rig.tick(t + 0.05)
        most["plan"] = max(most["plan"], len(rig.requests[-1].ground_ids))
        most["guard"] = max(most["guard"], len(core.ground.guard))
        k += 1

    for _ in range(4):
        genuine_period()
    for cycle in range(4):  # a flood of forged ids, then silence until they are dead
        t = T0 + 0.5 * k
        results = [core.on_fix(*good_fix("default", origin, f"x{cycle}-{j}", 10.0 * j, 0.0,
                                         t, 0), t) for j in range(200)]
        room = limit - len(genuine)
        assert results.count("created") == room
        assert results.count("refused") == 200 - room
        most["created"].add(results.count("created"))
        most["refused"].add(results.count("refused"))
        assert len(core.tracker) == limit
        assert len(core.ground.guard) <= 2 * limit + 1
        most["guard"] = max(most["guard"], len(core.ground.guard))
        genuine_period()
        assert len(rig.requests[-1].ground_ids) == limit
        for _ in range(int(core.tracker.params.dead_timeout_s / 0.5) + 2):
            genuine_period()
        assert set(core.tracker.vehicle_ids) == set(genuine)  # the forged ones died
    assert core.counters.fixes_refused == 4 * (200 - (limit - len(genuine)))
    assert all(request_inputs_finite(r) for r in rig.requests)
    (created,), (refused,) = most["created"], most["refused"]  # the same in every flood
    for name, value in (("floods", 4), ("ids_per_flood", 200), ("max_tracks", limit),
                        ("created_per_flood", created), ("refused_per_flood", refused),
                        ("plan_vehicles_max", most["plan"]), ("seq_guard_max", most["guard"])):
        figures(f"input_limits.forged_ids.{name}", value)


def test_the_scenario_vehicles_always_fit():
    rig = CoreRig(tracker=TrackerParams(max_tracks=1))
    assert rig.core.max_tracks == len(rig.core.scenario.ground)


def test_oversized_samples_reach_the_core_uncopied_and_are_counted():
    net = InMemoryNetwork()
    rx, tx = net.bus(), net.bus()
    got = []
    rx.subscribe("relay/**", lambda k, p: got.append(p))
    tx.publish("relay/a", b"x" * MAX_PAYLOAD_BYTES)
    tx.publish("relay/a", b"x" * (MAX_PAYLOAD_BYTES + 1))
    assert len(got[0]) == MAX_PAYLOAD_BYTES
    assert got[1] == Oversized(MAX_PAYLOAD_BYTES + 1, MAX_PAYLOAD_BYTES)
    assert rx.counters.oversized == 1
    rig = CoreRig()
    assert rig.core.on_fix(keys.ground_gps("default", "g1"), got[1], T0) == "invalid"
    assert rig.core.on_peer_plan(keys.uav_plan("default", 2), got[1], T0) == "invalid"
    assert rig.core.counters.fixes_invalid == 1 and rig.core.counters.plans_invalid == 1


def test_handler_errors_are_counted_and_kept_off_the_transport(caplog, figures):
    net = InMemoryNetwork()
    rx, tx = net.bus(), net.bus()

    def broken(key, payload):
        raise RuntimeError("handler bug")

    rx.subscribe("relay/**", broken)
    caplog.set_level(logging.ERROR, logger="protocol.links.bus")
    for _ in range(100):
        tx.publish("relay/a", b"{}")
    assert rx.counters.handler_errors == 100
    lines = [r for r in caplog.records if "bus handler failed" in r.getMessage()]
    assert len(lines) == 1
    figures("input_limits.handler_errors.count", rx.counters.handler_errors)
    figures("input_limits.handler_errors.log_lines", len(lines))


def test_zenoh_bus_hands_over_a_10_mib_sample_as_oversized(figures):
    port = free_port(socket.SOCK_STREAM)
    ep = f"tcp/127.0.0.1:{port}"
    rx = ZenohBus(zenoh_config(listen=[ep]))
    tx = zenoh.open(zenoh_config(connect=[ep]))
    got = []
    try:
        rx.subscribe("relay/**", lambda k, p: got.append((k, p)))
        rx.subscribe("relay/**", lambda k, p: 1 / 0)  # a broken handler next to it
        time.sleep(0.5)
        for payload in (b"small", b"x" * (10 * 2**20), b"after"):
            tx.put("relay/v1/default/ground/g1/gps", payload,
                   congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + 10.0
        while len(got) < 3 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert [p for _, p in got] == [b"small", Oversized(10 * 2**20, MAX_PAYLOAD_BYTES),
                                       b"after"]
        assert rx.counters.oversized == 2  # one per subscription
        assert rx.counters.handler_errors == 3
        big = got[1][1]
        figures("input_limits.zenoh_oversized.sample_mib", big.size_bytes // 2**20)
        figures("input_limits.zenoh_oversized.size_bytes", big.size_bytes)
        figures("input_limits.zenoh_oversized.limit_bytes", big.limit_bytes)
    finally:
        tx.close()
        rx.close()


def test_a_flapping_token_does_not_flood_the_log(caplog, figures):
    rig = CoreRig()
    caplog.set_level(logging.INFO, logger=CORE_LOG)
    key = keys.alive_uav("default", 2)
    for j in range(1000):
        t = T0 + 0.01 * j  # 1,000 appearances and withdrawals in 10 s
        rig.core.on_peer_liveliness(key, True, t)
        rig.core.on_peer_liveliness(key, False, t + 0.005)
    lines = [r for r in caplog.records if r.name == CORE_LOG]
    interval = rig.config.invalid_log_interval_s
    bound = 2 * (10.0 / interval + 1)
    assert len(lines) <= bound
    assert any("more since the last such message" in r.getMessage() for r in lines)
    figures("input_limits.flapping_token.flaps", 1000)
    figures("input_limits.flapping_token.log_lines", len(lines))
    figures("input_limits.flapping_token.bound", int(bound))


@pytest.mark.parametrize("skew_s", [-31.0, 31.0, 1e6])
def test_a_fix_stamped_far_from_its_arrival_cannot_lock_out_the_sender(skew_s):
    rig = CoreRig()
    core = rig.core
    origin = core.scenario.origin
    assert core.on_fix(*good_fix("default", origin, "g1", 0.0, 0.0, T0, 5), T0) == "created"
    # A forged fix with a huge sequence number, stamped far from now ...
    forged = good_fix("default", origin, "g1", 500.0, 500.0, T0 + skew_s, 2**62)
    assert core.on_fix(*forged, T0 + 0.1) == "misdated"
    # ... does not stop the genuine next one.
    assert core.on_fix(*good_fix("default", origin, "g1", 1.0, 0.0, T0 + 0.5, 6),
                       T0 + 0.5) == "accepted"
    np.testing.assert_allclose(core.tracker.track("g1").state.x[[0, 3]], [1.0, 0.0], atol=1.0)


def test_plans_outside_their_time_window_or_from_outside_the_fleet_are_refused():
    rig = CoreRig()
    core = rig.core
    assert core.on_peer_plan(*good_plan("default", 2, (0.0, 200.0, 100.0), T0 - 5.0, 1),
                             T0) == "misdated"
    assert core.on_peer_plan(*good_plan("default", 2, (0.0, 200.0, 100.0), T0 + 5.0, 2),
                             T0) == "misdated"
    assert core.on_peer_plan(*good_plan("default", 7, (0.0, 200.0, 100.0), T0, 3),
                             T0) == "foreign"
    key, payload = good_plan("default", 2, (0.0, 200.0, 100.0), T0, 4)
    obj = json.loads(payload)
    obj["times_s"] = [t + 100.0 for t in obj["times_s"]]
    assert core.on_peer_plan(key, json.dumps(obj).encode(), T0) == "misdated"
    assert core.on_peer_plan(*good_plan("default", 2, (0.0, 200.0, 100.0), T0, 5),
                             T0 + 0.1) == "used"
    c = core.counters
    assert (c.plans_misdated, c.plans_foreign, c.plans_used) == (3, 1, 1)
