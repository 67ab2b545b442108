"""The peer table: the other UAVs' latest plans, states and liveliness tokens.

Peers are planned around (separation) and through (relays). A peer's latest plan
(``uav/<id>/plan``) is its predicted trajectory: `companion.control.planning`
interpolates it to the horizon's times; one that ends before the horizon does is first
extended along its last segment (constant velocity, `extend_track`): a plan is at most
``peer_timeout_s`` old, so the extension is short, and it keeps the peer moving instead
of parking it. A one-point plan is held. A peer whose plan has gone stale but whose
token is alive and whose UavState (its telemetry) is fresh is flown on from that state
along its current circle (`circle_track`): still an obstacle to keep separated from,
and still a relay. A withdrawn token drops the peer at once; a plan older than
``peer_timeout_s`` drops it too. Plans and states are admitted by
`companion.core.admission.admit_uav_message`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from companion.control.planning import UavTrack
from companion.core.admission import SequenceGuard, admit_uav_message
from companion.core.counters import Counters, Warnings, short
from protocol import keys
from protocol.errors import MessageError, fmt_value
from protocol.messages import Oversized, Plan, UavState

__all__ = ["PeerTable", "extend_track", "circle_track"]

log = logging.getLogger("companion.core")  # one logger for the whole core

_LOG_CHARS = 160

_MIN_SEGMENT_S = 5e-4  # a shorter last segment gives no usable velocity


def extend_track(track: UavTrack, until_s: float) -> UavTrack:
    """``track`` with one more point at ``until_s`` along its last segment, if it ends
    before then (constant velocity). A one-point track, or one whose last segment is
    shorter than half a millisecond, is held instead."""
    t, p = track.times_s, track.positions_m
    if until_s <= t[-1] or t.size < 2 or t[-1] - t[-2] < _MIN_SEGMENT_S:
        return track
    v = (p[-1] - p[-2]) / (t[-1] - t[-2])
    end = p[-1] + v * (until_s - t[-1])
    if not np.all(np.isfinite(end)):
        return track
    return UavTrack(np.append(t, until_s), np.vstack([p, end]))


def circle_track(state: UavState, from_s: float, until_s: float, step_s: float = 1.0
                 ) -> UavTrack:
    """A peer flown on from its UavState along its current circle (a straight line at
    zero turn rate), at its ground speed, from ``from_s`` to ``until_s``:

        psi(t) = psi_0 + omega t,
        p(t) = p_0 + v (sin psi(t) - sin psi_0, cos psi_0 - cos psi(t)) / omega.
    """
    t = np.arange(from_s, until_s + step_s, step_s)
    dt = t - state.stamp_s
    psi0, omega, v = state.heading_rad, state.turn_rate_rad_s, state.speed_m_s
    if abs(omega) < 1e-6:
        dx, dy = v * dt * math.cos(psi0), v * dt * math.sin(psi0)
    else:
        psi = psi0 + omega * dt
        dx = v * (np.sin(psi) - math.sin(psi0)) / omega
        dy = v * (math.cos(psi0) - np.cos(psi)) / omega
    p0 = state.position_m
    pos = np.column_stack([p0[0] + dx, p0[1] + dy, np.full(len(t), p0[2])])
    return UavTrack(t, pos)



@dataclass
class _Peer:
    uav_id: int
    alive: bool = False
    withdrawn: bool = False  # token deleted and not seen again
    plan: Plan | None = None
    track: UavTrack | None = None
    received_s: float = -math.inf
    dropped: bool = False  # dropped (and logged) since its last plan
    state: UavState | None = None  # its latest telemetry, shared
    state_received_s: float = -math.inf



class PeerTable:
    """The peers of one UAV (module docstring); pure, time passed in."""

    def __init__(self, own_id: int, fleet_ids: frozenset[int], peer_timeout_s: float,
                 counters: Counters, warn: Warnings) -> None:
        self.own_id = own_id
        self.fleet_ids = fleet_ids
        self.peer_timeout_s = peer_timeout_s
        self.counters = counters
        self._warn = warn
        self._plan_seq = SequenceGuard()
        self._state_seq = SequenceGuard()
        self._peers: dict[int, _Peer] = {}

    def _plan_misdated(self, plan: Plan, now_s: float) -> str:
        """Why ``plan`` is outside the time window of its arrival ("" if it is not)."""
        w = self.peer_timeout_s
        if not abs(plan.stamp_s - now_s) <= w:
            return f"stamped {plan.stamp_s - now_s:+.1f} s from its arrival (window +-{w:g} s)"
        if plan.times_s[0] > now_s + w or plan.times_s[-1] < now_s - w:
            return (f"covers {plan.times_s[0] - now_s:+.1f}..{plan.times_s[-1] - now_s:+.1f} s "
                    f"from its arrival (window +-{w:g} s)")
        return ""

    def on_plan(self, key: str, payload: bytes | Oversized, now_s: float) -> str:
        """Feed one Plan; returns "used", "own", "dropped", "replayed", "misdated",
        "foreign" or "invalid"."""
        c = self.counters
        c.plans_received += 1
        a = admit_uav_message(key, payload, "plan", Plan, own_id=self.own_id,
                              fleet_ids=self.fleet_ids, now_s=now_s,
                              window_s=self.peer_timeout_s, guard=self._plan_seq,
                              misdated=self._plan_misdated)
        plan = a.msg
        if a.verdict == "invalid":
            c.plans_invalid += 1
            self._warn.warn("plan", now_s, "invalid plan on %s dropped: %s", short(key),
                            short(a.error))
            return "invalid"
        if a.verdict == "own":
            c.plans_own += 1
            return "own"
        if a.verdict == "foreign":
            c.plans_foreign += 1
            self._warn.warn("plan-foreign", now_s, "plan of UAV %d dropped: not a UAV of the "
                            "scenario", plan.uav_id)
            return "foreign"
        if a.verdict == "misdated":
            c.plans_misdated += 1
            self._warn.warn("plan-misdated", now_s, "plan of UAV %d seq %d %s: dropped",
                            plan.uav_id, plan.seq, a.why)
            return "misdated"
        if a.verdict == "replayed":
            c.plans_replayed += 1
            self._warn.warn("plan-replay", now_s, "plan of UAV %d seq %d is not newer than "
                            "the last one: dropped", plan.uav_id, plan.seq)
            return "replayed"
        peer = self._peer(plan.uav_id)
        if peer.withdrawn:
            c.plans_dropped += 1
            return "dropped"
        if peer.dropped:
            self._warn.warn(f"peer-{plan.uav_id}", now_s, "peer UAV %d is back: plan seq %d",
                            plan.uav_id, plan.seq, level=logging.INFO)
        elif peer.plan is None:
            log.info("peer UAV %d: first plan (seq %d)", plan.uav_id, plan.seq)
        peer.plan = plan
        peer.track = UavTrack(np.asarray(plan.times_s), np.asarray(plan.positions_m))
        peer.received_s = now_s
        peer.dropped = False
        c.plans_used += 1
        return "used"

    def _peer(self, uav_id: int) -> _Peer:
        """The record of ``uav_id``, made on first sight."""
        peer = self._peers.get(uav_id)
        if peer is None:
            peer = self._peers[uav_id] = _Peer(uav_id)
        return peer

    def on_state(self, key: str, payload: bytes | Oversized, now_s: float) -> str:
        """Feed one peer's UavState; returns "used", "own", "foreign", "misdated",
        "replayed" or "invalid"."""
        c = self.counters
        c.states_received += 1
        a = admit_uav_message(key, payload, "state", UavState, own_id=self.own_id,
                              fleet_ids=self.fleet_ids, now_s=now_s,
                              window_s=self.peer_timeout_s, guard=self._state_seq)
        if a.verdict == "invalid":
            c.states_invalid += 1
            self._warn.warn("state", now_s, "invalid peer state on %s dropped: %s",
                            short(key), short(a.error))
            return "invalid"
        if a.verdict == "own":
            return "own"
        if a.verdict != "new":  # foreign, misdated, replayed
            c.states_invalid += 1
            return a.verdict
        st = a.msg
        peer = self._peer(st.uav_id)
        peer.state, peer.state_received_s = st, now_s
        return "used"

    def on_liveliness(self, key: str, alive: bool, now_s: float) -> None:
        """A peer's liveliness token appeared (``alive``) or was withdrawn."""
        try:
            _, kind, key_id = keys.parse_key(key)
            if kind != "alive":
                raise MessageError("key", f"not a liveliness key: {key!r}")
            uav_id = int(key_id)
            if str(uav_id) != key_id or uav_id not in self.fleet_ids:
                raise ValueError
        except (MessageError, ValueError):
            self.counters.liveliness_invalid += 1
            self._warn.warn("alive", now_s, "liveliness event on %s ignored: not a UAV of "
                            "the scenario", fmt_value(key, _LOG_CHARS))
            return
        if uav_id == self.own_id:
            return
        peer = self._peer(uav_id)
        if alive:
            if not peer.alive or peer.withdrawn:
                self._warn.warn(f"alive-{uav_id}", now_s, "peer UAV %d is alive", uav_id,
                                level=logging.INFO)
            peer.alive, peer.withdrawn = True, False
            return
        peer.alive, peer.withdrawn = False, True
        if peer.plan is not None:
            self.counters.peers_dropped += 1
        self._warn.warn(f"gone-{uav_id}", now_s, "peer UAV %d withdrew its token: dropped",
                        uav_id, level=logging.INFO)
        peer.plan, peer.track, peer.dropped = None, None, True

    def expire(self, now_s: float) -> None:
        """Drop the peers whose latest plan is older than ``peer_timeout_s``."""
        timeout = self.peer_timeout_s
        for peer in self._peers.values():
            if peer.plan is not None and now_s - peer.received_s > timeout:
                log.info("peer UAV %d dropped: no plan for %.1f s", peer.uav_id,
                         now_s - peer.received_s)
                self.counters.peers_dropped += 1
                peer.plan, peer.track, peer.dropped = None, None, True


    def active(self, now_s: float, until_s: float | None = None) -> dict[int, UavTrack]:
        """The peers planned around at ``now_s`` and their latest trajectories; a live
        peer without a fresh plan but with a fresh state is flown on from that state
        until ``until_s`` (`circle_track`)."""
        self.expire(now_s)
        out = {}
        for i, p in sorted(self._peers.items()):
            if p.track is not None:
                out[i] = p.track
            elif until_s is not None and p.alive and not p.withdrawn and p.state is not None \
                    and now_s - p.state_received_s <= self.peer_timeout_s:
                out[i] = circle_track(p.state, p.state.stamp_s, until_s)
                self.counters.peers_extrapolated += 1
        return out
