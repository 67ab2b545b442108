"""relay-companion puts the scenario's airspace on relay-sitl as its fence before it asks
for GUIDED / OFFBOARD: real processes, real UDP, through the hardening tests' relay
(which timestamps every frame and can hold back message kinds).

* Both profiles: the fence goes up (MISSION_COUNT, the items, MISSION_ACK), is read back,
  its parameters set and echoed, and only then the first SET_MODE goes out.
* The relay holds back MISSION_ITEM_INT: the upload never completes, and the companion
  never asks for GUIDED and never commands, while it keeps trying.
* ``--no-fence-upload``: no mission-protocol message at all, GUIDED at once.
* An ArduPlane release without GUIDED_TIMEOUT (relay-sitl ``--release 4.5``) is flown too.
"""

from __future__ import annotations

import time

import pytest

from protocol.px4_offboard import OFFBOARD_CUSTOM_MODE
from tests.companion.daemon.fakes import AIRSPACE_JSON
from tests.hardening.support import (
    GUIDED,
    LOITER,
    Relay,
    companion,
    free_port,
    sitl,
    stop_all,
    write_scenario,
)

pytestmark = [pytest.mark.system, pytest.mark.timeout(300)]

READY = "relay-companion UAV 1 ready"
PROFILES = {
    "ardupilot": dict(sitl=(), companion=(), guided=GUIDED, last_param="FENCE_ENABLE"),
    "px4": dict(sitl=("--profile", "px4"), companion=("--autopilot", "px4"),
                guided=OFFBOARD_CUSTOM_MODE, last_param="GF_MAX_VER_DIST"),
}


def _up(relay: Relay, kind: str, forwarded_only: bool = True):
    return [s for s in relay.snapshot() if s.up and s.kind == kind
            and (s.forwarded or not forwarded_only)]


@pytest.mark.parametrize("profile", list(PROFILES))
def test_the_fence_is_confirmed_before_the_first_mode_request(tmp_path, profile, figures):
    p = PROFILES[profile]
    scenario = write_scenario(tmp_path, airspace=AIRSPACE_JSON)
    port = free_port()
    relay = Relay(port)
    comp = companion(tmp_path, scenario, port, *p["companion"])
    ap = sitl(tmp_path, scenario, [relay.link], *p["sitl"])
    try:
        assert comp.wait_log(READY, 120), comp.tail()
        t_mode = relay.wait_for(lambda: relay.mode_after(0.0, p["guided"]), 30, [ap, comp])
        assert t_mode, comp.tail() + ap.tail()
        assert relay.wait_for(lambda: relay.commands().size >= 2, 10, [ap, comp])
        seen = relay.snapshot()
    finally:
        stop_all([comp, ap])
        relay.close()
    first_set_mode = min(s.t_s for s in seen if s.up and s.kind == "SET_MODE")
    items = [s for s in seen if s.up and s.kind == "MISSION_ITEM_INT"]
    assert len({s.msg.seq for s in items}) == 7  # 4 keep-in + 3 no-fly vertices
    acks = [s for s in seen if not s.up and s.kind == "MISSION_ACK"]
    assert acks and acks[0].msg.type == 0  # the autopilot accepted the upload
    echoed = [s for s in seen if not s.up and s.kind == "PARAM_VALUE"
              and s.msg.param_id == p["last_param"]]
    assert echoed, "the last fence parameter was never confirmed"
    # nothing asked for GUIDED / OFFBOARD before the last confirmation arrived
    assert first_set_mode > echoed[0].t_s
    assert min(s.t_s for s in seen if s.up and s.kind == "SET_ATTITUDE_TARGET") > \
        acks[0].t_s
    log = comp.log()
    assert "fence uploaded: 7 item(s)" in log and "fence confirmed on the autopilot" in log
    assert "fence: 7 item(s), 2 polygon(s) stored" in ap.log()
    print(f"\n[{profile}] first SET_MODE {first_set_mode - echoed[0].t_s:.3f} s after the "
          f"fence was confirmed")
    figures(f"companion_fence.{profile}.items", len({s.msg.seq for s in items}))
    figures(f"companion_fence.{profile}.first_set_mode_after_s", first_set_mode - echoed[0].t_s)


def test_without_a_confirmed_fence_guided_is_never_requested(tmp_path, figures):
    scenario = write_scenario(tmp_path, airspace=AIRSPACE_JSON)
    port = free_port()
    relay = Relay(port)
    relay.block_up = {"MISSION_ITEM_INT"}  # the upload can never complete
    comp = companion(tmp_path, scenario, port)
    ap = sitl(tmp_path, scenario, [relay.link])
    try:
        assert comp.wait_log(READY, 120), comp.tail()
        assert relay.wait_for(lambda: _up(relay, "MISSION_ITEM_INT", False), 20, [ap, comp])
        time.sleep(15.0)
        assert comp.alive() and ap.alive()
        seen = relay.snapshot()
    finally:
        stop_all([comp, ap])
        relay.close()
    assert not [s for s in seen if s.up and s.kind in ("SET_MODE", "SET_ATTITUDE_TARGET")]
    assert {m for _, m in relay.modes()} == {LOITER}
    assert [s for s in seen if s.up and s.kind == "MISSION_COUNT"]  # it kept trying
    assert "fence not confirmed" in comp.log()
    t_item = min(s.t_s for s in seen if s.up and s.kind == "MISSION_ITEM_INT")
    figures("companion_fence.blocked.watched_s", seen[-1].t_s - t_item)
    figures("companion_fence.blocked.set_mode", sum(s.up and s.kind == "SET_MODE" for s in seen))
    figures("companion_fence.blocked.commands",
            sum(s.up and s.kind == "SET_ATTITUDE_TARGET" for s in seen))
    figures("companion_fence.blocked.mission_counts",
            sum(s.up and s.kind == "MISSION_COUNT" for s in seen))


def test_no_fence_upload_commands_without_a_fence(tmp_path, figures):
    scenario = write_scenario(tmp_path, airspace=AIRSPACE_JSON)
    port = free_port()
    relay = Relay(port)
    relay.block_up = {"MISSION_ITEM_INT"}
    comp = companion(tmp_path, scenario, port, "--no-fence-upload")
    ap = sitl(tmp_path, scenario, [relay.link])
    try:
        assert comp.wait_log(READY, 120), comp.tail()
        assert relay.wait_for(lambda: relay.mode_after(0.0, GUIDED), 30, [ap, comp])
        assert relay.wait_for(lambda: relay.commands().size >= 4, 10, [comp])
        seen = relay.snapshot()
    finally:
        stop_all([comp, ap])
        relay.close()
    assert not [s for s in seen if s.up and s.kind.startswith("MISSION")]
    figures("companion_fence.no_upload.mission_messages",
            sum(s.up and s.kind.startswith("MISSION") for s in seen))
    figures("companion_fence.no_upload.commands",
            sum(s.up and s.kind == "SET_ATTITUDE_TARGET" for s in seen))


def test_a_release_without_guided_timeout_is_flown_with_its_3_s(tmp_path):
    """ArduPlane 4.5 has no GUIDED_TIMEOUT: the companion's read goes unanswered (as
    ArduPilot answers an unknown name: not at all), it assumes the hard-coded 3 s, and
    flies all the same."""
    scenario = write_scenario(tmp_path)
    port = free_port()
    relay = Relay(port)
    comp = companion(tmp_path, scenario, port)
    ap = sitl(tmp_path, scenario, [relay.link], "--release", "4.5")
    try:
        assert comp.wait_log(READY, 120), comp.tail()
        assert relay.wait_for(lambda: relay.mode_after(0.0, GUIDED), 30, [ap, comp])
        assert comp.wait_log("the autopilot has no parameter GUIDED_TIMEOUT", 10), comp.tail()
        assert relay.wait_for(lambda: relay.commands().size >= 6, 10, [comp])
        seen = relay.snapshot()
    finally:
        stop_all([comp, ap])
        relay.close()
    reads = [s for s in seen if s.up and s.kind == "PARAM_REQUEST_READ"]
    assert len(reads) == 3 and all(s.msg.param_id == "GUIDED_TIMEOUT" for s in reads)
    assert not [s for s in seen if not s.up and s.kind == "PARAM_VALUE"]
