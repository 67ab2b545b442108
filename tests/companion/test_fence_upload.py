"""The fence upload state machine against relay-sitl's autopilot object (in process, every
message through MAVLink bytes): round trip, verify-only, losses, refusals, retries; and
the parameter query that tells an absent parameter from a slow answer."""

from __future__ import annotations

import pytest

from companion.autopilot.fence_upload import FenceParam, FenceState, FenceUpload
from companion.autopilot.param_query import ParamQuery, QueryState
from companion.autopilot.setup import fence_plan
from protocol.fence_items import fence_items
from protocol.mavlink_commands import mavlink2
from sitl_sim.autopilot import AutopilotConfig, make_autopilot
from tests.companion.daemon.fakes import AIRSPACE_JSON, scenario

M = mavlink2


class Link:
    """The companion (sys 1, comp 191) and the autopilot object, over MAVLink bytes, on
    a simulated clock. ``drop(k, msg)`` loses the k-th message to the autopilot."""

    def __init__(self, profile="ardupilot", release=None, drop=None):
        self.scenario = scenario(AIRSPACE_JSON)
        self.ap = make_autopilot(AutopilotConfig.from_scenario(self.scenario, 1,
                                                               profile=profile,
                                                               release=release))
        self.co = M.MAVLink(None, 1, 191)
        self.apm = M.MAVLink(None, 1, 1)
        self.drop = drop
        self.sent: list = []
        self.now_s = 0.0

    def _wire(self, msg, mav):
        return M.MAVLink(None).parse_char(msg.pack(mav))

    def exchange(self, machine, messages) -> None:
        queue = list(messages)
        while queue:
            msg = queue.pop(0)
            self.sent.append(msg)
            if self.drop is not None and self.drop(len(self.sent), msg):
                continue
            for out in self.ap.handle(self._wire(msg, self.co)):
                queue += machine.on_message(self._wire(out.msg, self.apm), self.now_s)

    def run(self, machine, until_s=60.0, step_s=0.1):
        self.exchange(machine, machine.start(self.now_s))
        while self.now_s < until_s and machine.state is not FenceState.CONFIRMED:
            self.now_s = round(self.now_s + step_s, 6)
            for out in self.ap.advance(self.now_s):  # its own resends and timeouts
                if out.msg.get_type().startswith(("MISSION", "PARAM_VALUE")):
                    self.exchange(machine, machine.on_message(self._wire(out.msg, self.apm),
                                                              self.now_s))
            self.exchange(machine, machine.poll(self.now_s))
        return machine

    def kinds(self):
        return [m.get_type() for m in self.sent]


def upload(link, **kw):
    home = link.ap.home_enu_m[2]
    items, params = fence_plan(link.scenario, link.ap.config.profile, home)
    return FenceUpload(items, params, target_system=1, **kw)


@pytest.mark.parametrize("profile", ["ardupilot", "px4"])
def test_round_trip_then_verify_only(profile):
    link = Link(profile)
    fu = link.run(upload(link))
    assert fu.confirmed and fu.attempts == 1
    items = fence_items(link.scenario.airspace, link.scenario.origin)
    assert link.ap.fence.transfer.items == items and len(items) == 7
    kinds = link.kinds()
    # download (empty) -> upload of 7 -> download of 7 to verify -> parameters
    assert kinds[0] == "MISSION_REQUEST_LIST" and kinds.count("MISSION_ITEM_INT") == 7
    assert kinds.count("MISSION_REQUEST_INT") == 7 and kinds.count("MISSION_ACK") == 1
    if profile == "ardupilot":
        assert [m.param_id for m in link.sent if m.get_type() == "PARAM_SET"] == [
            "FENCE_ALT_MIN", "FENCE_ALT_MAX", "FENCE_TYPE", "FENCE_ENABLE"]
        assert link.ap.params["FENCE_ENABLE"] == 1 and link.ap.params["FENCE_TYPE"] == 13
    else:
        assert link.ap.params["GF_MAX_VER_DIST"] == pytest.approx(160.0 - link.ap.home_enu_m[2])
    assert any("uploaded" in e for e in fu.events) and any("confirmed" in e for e in fu.events)
    # A companion restarting finds the fence in place: it reads it back, uploads nothing.
    link.sent.clear()
    again = link.run(upload(link))
    assert again.confirmed and "MISSION_COUNT" not in link.kinds()


def test_losses_are_resent_until_confirmed():
    link = Link(drop=lambda k, msg: k % 4 == 0)  # every 4th message to the autopilot lost
    fu = link.run(upload(link))
    assert fu.confirmed
    assert link.ap.fence.transfer.items == fu.items


def test_an_unanswered_autopilot_fails_then_retries_after_the_backoff():
    link = Link(drop=lambda k, msg: True)  # nothing arrives
    fu = upload(link, retry_s=1.0, tries=3, backoff_s=5.0)
    link.run(fu, until_s=4.05)
    assert fu.state is FenceState.FAILED and "no answer to the fence download" in fu.events[-1]
    assert link.kinds() == ["MISSION_REQUEST_LIST"] * 3
    link.run(fu, until_s=9.5)
    assert fu.attempts == 2  # a second attempt started 5 s after the failure


def test_a_refused_parameter_fails_the_attempt():
    link = Link()
    items, _ = fence_plan(link.scenario, "ardupilot", 0.0)
    # FENCE_ALT_MAX above the stand-in's range: it keeps its value and answers that.
    fu = FenceUpload(items, (FenceParam("FENCE_ALT_MAX", 1e9),), target_system=1)
    link.run(fu, until_s=0.5)
    assert fu.state is FenceState.FAILED and "FENCE_ALT_MAX is 100" in fu.events[-1]
    assert link.ap.fence.transfer.items == items  # the polygons themselves went up


def test_a_read_back_that_differs_is_not_confirmed():
    link = Link()
    fu = upload(link)
    out = fu.start(0.0)
    assert [m.get_type() for m in out] == ["MISSION_REQUEST_LIST"]
    src = M.MAVLink(None, 1, 1)

    def reply(msg):
        return M.MAVLink(None).parse_char(msg.pack(src))

    # The autopilot claims one item; it is not ours: upload. After the upload's ACK the
    # read back claims a count that differs: that attempt fails.
    out = fu.on_message(reply(M.MAVLink_mission_count_message(1, 191, 1, 1)), 0.1)
    assert [m.get_type() for m in out] == ["MISSION_COUNT"] and fu.state is FenceState.UPLOAD
    for seq in range(len(fu.items)):
        out = fu.on_message(reply(M.MAVLink_mission_request_int_message(1, 191, seq, 1)), 0.2)
        assert out[0].seq == seq
    out = fu.on_message(reply(M.MAVLink_mission_ack_message(1, 191, 0, 1)), 0.3)
    assert fu.state is FenceState.VERIFY
    fu.on_message(reply(M.MAVLink_mission_count_message(1, 191, 3, 1)), 0.4)
    assert fu.state is FenceState.FAILED and "differs" in fu.events[-1]
    # messages from elsewhere are ignored
    other = M.MAVLink(None, 9, 1)
    assert fu.on_message(M.MAVLink(None).parse_char(
        M.MAVLink_mission_count_message(1, 191, 0, 1).pack(other)), 0.5) == []


def test_nothing_to_upload_is_confirmed_at_once():
    fu = FenceUpload((), (), target_system=1)
    assert fu.confirmed and not fu.needed and fu.start(0.0) == [] and fu.poll(9.0) == []
    with pytest.raises(ValueError, match="retry_s"):
        FenceUpload((), (), target_system=1, retry_s=0.0)


@pytest.mark.parametrize("release, state, value", [
    (None, QueryState.ANSWERED, 5.0),  # ArduPlane master: GUIDED_TIMEOUT set and echoed
    ("4.5", QueryState.ABSENT, None),  # a release without it: no answer at all
])
def test_param_query_tells_absent_from_answered(release, state, value):
    link = Link(release=release)
    q = ParamQuery("GUIDED_TIMEOUT", 5.0, target_system=1, retry_s=1.0, tries=3)
    sent = q.start(0.0)
    t = 0.0
    while q.state is QueryState.PENDING and t < 10.0:
        for msg in sent:
            for out in link.ap.handle(link._wire(msg, link.co)):
                q.on_message(link._wire(out.msg, link.apm))
        t += 0.5
        sent = q.poll(t)
    assert q.state is state and q.value == value
    if state is QueryState.ABSENT:
        assert q._sends == 3 and t == pytest.approx(3.0)
    with pytest.raises(ValueError, match="name"):
        ParamQuery("X" * 17, target_system=1)
