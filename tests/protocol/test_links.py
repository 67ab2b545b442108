"""The shared links layer: MAVLink URLs and the receive loop, the signed sender, the
dropped-input warnings, the one Zenoh config builder, and the stand-ins on the Bus."""

from __future__ import annotations

import json
import logging
import os

import numpy as np
import pytest

from protocol import keys
from protocol.links.bus import BusError, InMemoryNetwork
from protocol.links.logs import DropWarner
from protocol.links.mavlink import (
    LinkError,
    MavlinkUrl,
    drain,
    open_connection,
    open_mavutil,
    parse_mavlink_url,
)
from protocol.links.signing import LinkSigning, load_signing_key
from protocol.links.zenoh_config import check_endpoint, config_json5, zenoh_config
from protocol.messages import MAX_PAYLOAD_BYTES, TruthSample, encode
from protocol.signing import TICKS_PER_S, TimestampClock, read_timestamp_file, timestamp_path

KEY = bytes(range(1, 33))


# -- MAVLink URLs ----------------------------------------------------------------------
@pytest.mark.parametrize("url, want", [
    ("udpin:0.0.0.0:14550", MavlinkUrl("udpin:0.0.0.0:14550", "udpin", "udpin:0.0.0.0:14550",
                                       host="0.0.0.0", port=14550)),
    ("udp:127.0.0.1:0", MavlinkUrl("udp:127.0.0.1:0", "udp", "udp:127.0.0.1:0",
                                   host="127.0.0.1", port=0)),
    ("/dev/ttyUSB0", MavlinkUrl("/dev/ttyUSB0", "serial", "/dev/ttyUSB0")),
    ("/dev/ttyUSB0,57600", MavlinkUrl("/dev/ttyUSB0,57600", "serial", "/dev/ttyUSB0",
                                      baud=57600)),
    ("COM3,921600", MavlinkUrl("COM3,921600", "serial", "COM3", baud=921600)),
])
def test_urls_are_parsed_into_what_mavutil_opens(url, want):
    assert parse_mavlink_url(url) == want


def test_the_rules_of_each_program():
    # relay-sitl also takes UDP broadcast, and hands mcast: and the like to pymavlink.
    with pytest.raises(LinkError, match="unsupported URL"):
        parse_mavlink_url("mcast:", "--link")
    assert parse_mavlink_url("mcast:", "--link", passthrough=("mcast",)).scheme == "mcast"
    with pytest.raises(LinkError, match="unsupported URL"):
        parse_mavlink_url("udpbcast:127.255.255.255:14550")
    assert parse_mavlink_url("udpbcast:127.255.255.255:14550",
                             extra_schemes=("udpbcast",)).port == 14550
    # relay-mavlink-bridge retries a link whose host does not resolve yet.
    with pytest.raises(LinkError, match="cannot resolve") as info:
        parse_mavlink_url("tcp:no-such-host.invalid:5760", "--link")
    assert info.value.path == "--link"
    assert parse_mavlink_url("tcp:no-such-host.invalid:5760", resolve=False).host == \
        "no-such-host.invalid"


def test_a_serial_link_needs_pyserial_or_says_so():
    # Opening a device that is not there is a LinkError naming the flag, never a traceback.
    with pytest.raises(LinkError, match="cannot open") as info:
        open_connection(parse_mavlink_url("/dev/relay-no-such-device,57600"), "--link")
    assert info.value.path == "--link"


def test_mavutil_speaks_mavlink_2():
    mavutil = open_mavutil()
    assert os.environ["MAVLINK20"] == "1"
    assert mavutil.mavlink.WIRE_PROTOCOL_VERSION == "2.0"


# -- the receive loop --------------------------------------------------------------------
def test_drain_stops_at_the_budget_or_the_first_empty_read():
    reads = iter([(b"a", 1), (b"b", 2), (b"", None), (b"c", 3)])
    assert list(drain(lambda: next(reads), 10)) == [(b"a", 1), (b"b", 2)]
    flood = iter([(b"x", None)] * 100)
    assert len(list(drain(lambda: next(flood), 7))) == 7
    assert len(list(flood)) == 93  # nothing read beyond the budget


def test_drain_ends_on_a_read_error_or_hands_it_on(caplog):
    def broken():
        raise ConnectionResetError("peer reset")

    with caplog.at_level(logging.DEBUG, logger="protocol.links.mavlink"):
        assert list(drain(broken, 5, what="link 3")) == []
    assert "link 3: receive error: peer reset" in caplog.text

    def lost(exc):
        raise RuntimeError(f"lost: {exc}")

    with pytest.raises(RuntimeError, match="lost: peer reset"):
        list(drain(broken, 5, on_error=lost))


# -- the signed sender ------------------------------------------------------------------
class _Mav:
    class signing:  # noqa: N801 - the attribute pymavlink's MAVLink object has
        timestamp = 0


def test_the_sender_persists_a_lease_ahead_and_the_exact_last_value(tmp_path):
    key_file = tmp_path / "k.key"
    key_file.write_text(KEY.hex())
    key_file.chmod(0o600)
    signing = LinkSigning.from_key_file(key_file, 7, 191)
    assert signing.key == KEY and KEY.hex() not in repr(signing)
    assert signing.timestamp_file == timestamp_path(key_file, 7, 191)
    mav = _Mav()
    signing.stamp(mav, 1.7e9)
    first = mav.signing.timestamp
    mark = read_timestamp_file(signing.timestamp_file)
    assert mark > first  # written before the timestamp was used, a lease ahead
    for k in range(1, 50):
        signing.stamp(mav, 1.7e9 + 0.01 * k)
    assert read_timestamp_file(signing.timestamp_file) == mark  # the lease still holds
    signing.close()
    assert read_timestamp_file(signing.timestamp_file) == mav.signing.timestamp
    # A restart begins above everything sent, even with the wall clock set back.
    again = LinkSigning.from_key_file(key_file, 7, 191)
    again.stamp(mav, 1.6e9)
    assert mav.signing.timestamp > first + 48 * TICKS_PER_S // 100


def test_a_timestamp_file_that_cannot_be_written_is_logged_at_a_limited_rate(tmp_path, caplog):
    now = [0.0]
    signing = LinkSigning(KEY, TimestampClock(0, lease_s=0.001), tmp_path / "no" / "ts",
                          monotonic=lambda: now[0])
    mav = _Mav()
    with caplog.at_level(logging.WARNING, logger="protocol.links.signing"):
        for k in range(100):
            now[0] = 0.1 * k  # 10 s of sending
            signing.stamp(mav, 1.7e9 + 0.1 * k)
    lines = [r for r in caplog.records if "cannot persist" in r.getMessage()]
    assert len(lines) == 2  # at 0 s and 5 s
    assert mav.signing.timestamp > 0  # the timestamps still follow the wall clock


def test_a_readable_key_file_is_warned_of(tmp_path, caplog):
    key_file = tmp_path / "k.key"
    key_file.write_bytes(KEY)
    key_file.chmod(0o644)
    with caplog.at_level(logging.WARNING, logger="protocol.links.signing"):
        assert load_signing_key(key_file) == KEY
    assert "readable by other users" in caplog.text and KEY.hex() not in caplog.text


# -- dropped input ------------------------------------------------------------------------
def test_drop_warnings_give_the_count_since_the_last_and_the_total(caplog):
    warner = DropWarner(logging.getLogger("t.drops"), "MAVLink input", 5.0)
    counts = {"bad_frames": 0, "replayed": 0}
    with caplog.at_level(logging.WARNING, logger="t.drops"):
        for k in range(100):  # 10 s: a bad frame every 0.1 s, one replay at 2 s
            counts["bad_frames"] += 1
            counts["replayed"] += k == 20
            warner.warn(counts, ("bad_frames", "replayed"), 0.1 * k)
    assert [r.getMessage() for r in caplog.records] == [
        "MAVLink input: 1 bad_frames frame(s) dropped since the last warning (1 in all)",
        "MAVLink input: 1 replayed frame(s) dropped since the last warning (1 in all)",
        "MAVLink input: 50 bad_frames frame(s) dropped since the last warning (51 in all)",
    ]


# -- the Zenoh config builder --------------------------------------------------------------
def _get(conf, key):
    return json.loads(conf.get_json(key))


def test_one_builder_for_every_session_the_project_opens(tmp_path):
    router = zenoh_config(listen=["tcp/127.0.0.1:7447"], mode="router", lease_s=4.0,
                          scouting="off")
    assert _get(router, "mode") == "router"
    assert _get(router, "transport/link/tx/lease") == 4000
    assert _get(router, "transport/link/tx/keep_alive") == 4
    assert _get(router, "scouting/multicast/enabled") is False
    # "auto": off only with explicit endpoints; "file": as the file says.
    assert _get(zenoh_config(), "scouting/multicast/enabled") is None  # Zenoh's default
    assert _get(zenoh_config(connect=["tcp/127.0.0.1:7447"]), "scouting/multicast/enabled") \
        is False
    f = tmp_path / "z.json5"
    f.write_text('{ scouting: { multicast: { enabled: true } } }')
    kept = zenoh_config(f, listen=["tcp/127.0.0.1:0"], mode="router", scouting="file")
    assert _get(kept, "scouting/multicast/enabled") is True
    assert _get(kept, "listen/endpoints") == ["tcp/127.0.0.1:0"]


def test_the_children_get_the_same_settings_as_text():
    text = config_json5(["tcp/127.0.0.1:7447"], mode="client", lease_s=4.0, scouting="off")
    import zenoh

    from_text = zenoh.Config.from_json5(text)
    direct = zenoh_config(connect=["tcp/127.0.0.1:7447"], mode="client", lease_s=4.0,
                          scouting="off")
    assert str(from_text) == str(direct)


def test_builder_errors_name_the_flag(tmp_path):
    with pytest.raises(BusError) as info:
        zenoh_config(tmp_path / "missing.json5", flag_prefix="--")
    assert info.value.path == "--config"
    with pytest.raises(BusError) as info:
        zenoh_config(mode="satellite")
    assert info.value.path == "--zenoh-mode"
    with pytest.raises(BusError) as info:
        zenoh_config(connect=["not an endpoint"])
    assert info.value.path == "--zenoh-connect"
    with pytest.raises(BusError, match="lease_s"):
        zenoh_config(lease_s=0.0)
    with pytest.raises(BusError, match="Zenoh locator") as info:
        check_endpoint("tcp/nowhere", "--listen")
    assert info.value.path == "--listen"


# -- the stand-ins ride on the Bus ------------------------------------------------------------
def test_ground_publishes_through_the_bus():
    from protocol.scenario import load_scenario
    from sitl_sim.ground.cli import BusSink
    from sitl_sim.ground.publisher import GroundPublisher
    from sitl_sim.ground.traffic import Traffic
    from sitl_sim.scenarios import DEFAULT_SCENARIO

    scenario = load_scenario(DEFAULT_SCENARIO)
    net = InMemoryNetwork()
    fixes: list[str] = []
    truths: list[str] = []
    rx = net.bus()
    rx.subscribe(keys.ground_gps_all(keys.DEFAULT_FLEET), lambda key, _: fixes.append(key))
    rx.subscribe(keys.truth_ground_all(keys.DEFAULT_FLEET), lambda key, _: truths.append(key))
    traffic = Traffic.from_scenario(scenario, np.random.default_rng(0))
    publisher = GroundPublisher(traffic, BusSink(net.bus()), scenario.origin, epoch_unix_s=1.7e9)
    publisher.publish_until(1.0)
    assert publisher.stats.fixes > 0 and publisher.stats.truths > 0
    assert (len(fixes), len(truths)) == (publisher.stats.fixes, publisher.stats.truths)


def test_the_truth_follower_rides_on_the_bus():
    from sitl_sim.harness.live import TruthFollower

    net = InMemoryNetwork()
    tx, rx = net.bus(), net.bus()
    follower = TruthFollower(rx, ["a", "b"])
    tx.declare_token(keys.alive_uav("default", 3))
    for gid, x in (("a", 1.0), ("b", 2.0)):
        tx.publish(keys.truth_ground("default", gid),
                   encode(TruthSample(gid, (x, 0.0, 1.5), 0, 1.7e9)))
    tx.publish(keys.truth_ground("default", "a"), b"x" * (MAX_PAYLOAD_BYTES + 1))
    (epoch,) = follower.poll()
    assert epoch.complete and epoch.positions_m[:, 0].tolist() == [1.0, 2.0]
    assert follower.alive == {3: True} and follower.invalid == 1  # the oversized sample
    tx.close()
    follower.poll()
    assert follower.alive == {3: False}
    follower.close()
