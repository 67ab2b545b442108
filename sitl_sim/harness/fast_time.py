"""The mission in fast time, in one process: the same world, the same companions, no clock.

Theory of operation. `FastWorld` wires, in memory, exactly the pieces the real-time
mission runs as separate processes:

- the bus: the shipped `protocol.links.bus.InMemoryNetwork`, one `InMemoryBus` for
  each companion, one for the ground traffic and one for the harness, with the real
  keys, the real payload limits and real liveliness tokens (each companion declares its
  own; its peers see them appear, as over Zenoh). A companion's subscriptions put what
  arrives in its inbox, which it reads before each tick and after the period's plans
  are out (`FastWorld._drain`), as the service drains its inbox;
- ground traffic: `sitl_sim.ground.publisher.GroundPublisher` over `Traffic` (seeded as
  relay-ground seeds it), publishing on its bus: GPS fixes at the GPS rate, truth at
  1 / T_s (to the harness's subscription);
- one autopilot per UAV: the pure state machine relay-sitl wraps, of the profile
  ``autopilot`` names (`sitl_sim.autopilot.make_autopilot`: ArduPlane's `Autopilot`,
  which starts in LOITER and obeys SET_ATTITUDE_TARGET's roll only in GUIDED, or
  `Px4Autopilot`, which starts in AUTO_LOITER and flies offboard attitude setpoints in
  OFFBOARD), stepped on its physics grid (``sitl.rate_hz``), like the process;
- one `companion.core.CompanionCore` per UAV, the pure core of relay-companion
  (tracker, planner, link supervision), driven by the same `companion.core.ControlCycle`
  as the daemon, with the inline runner. Every message between an autopilot and its
  companion is packed into MAVLink 2 bytes and parsed back, as over UDP, so float32
  fields round exactly as on the wire; the companion's 1 Hz heartbeat is sent too.

Telemetry. The autopilots stream at the rates the companions request (10 Hz position
and attitude), as relay-sitl does; the streams no companion reads (SYS_STATUS,
GPS_RAW_INT, HOME_POSITION, EXTENDED_SYS_STATE) are switched off by the harness, as a
ground station on the link would, since building them is most of an autopilot's cost.

One control period [t_k, t_(k+1)) of T_s:

    0. the `FaultPlan` (`sitl_sim.harness.fault_plan`), if any, is applied: a UAV
       lost at its time; each fix and peer plan reaching an inbox may be lost;
    1. traffic published up to t_k; every GPS fix reaches every companion's inbox;
    2. the recorder scores the TRUE network at t_k (`MissionRecorder`);
    3. every companion polls and ticks at t_k (`ControlCycle.tick`, inline): the command
       of tick t_k goes to its autopilot at once, then it plans for t_(k+1); its
       UavState, its Plan and its CompanionReport (every ``diag_every_ticks``) are
       published, and read by the peers before the next tick (the bus delivers within
       milliseconds). The harness records the reports from the diag topic in one
       `sitl_sim.harness.diagnostics.ReportLog` per UAV, as in a real-time run, and a
       last one when the mission ends. With a plan pool (``plan_processes``, or
       ``plan_threads`` > 1: `sitl_sim.harness.plan_pool`) the plans are solved while
       step 4 runs and collected after it, in UAV order, before the next tick, and what
       they published is read then, as of t_k; the records are the same;
    4. the autopilots fly to t_(k+1), one physics step at a time; their telemetry
       reaches the companions with the simulated time it was produced at. A HEARTBEAT
       (or a reply) is handed over at once and the companion's link supervision runs
       (`CompanionCore.poll`), as the service polls after every read of its link, so
       GUIDED is requested as soon as the first heartbeat arrives, and the fence upload
       (`companion.autopilot.fence_upload`) runs its whole exchange at once. A PX4 companion's
       setpoints between ticks go out when they are due (`CompanionCore.next_setpoint_s`),
       on the physics grid. Positions, attitudes
       and speeds wait until the companion next reads its snapshot, and only the latest
       of each kind is handed over (`FastWorld._flush`): the snapshot keeps only the
       latest of each anyway, so the companion plans from exactly what it would hold.

Start. Each autopilot may boot later than the traffic (``aircraft_start_s``), as in a
real-time run, where the SITLs start once relay-ground publishes; until then its UAV
sits at its start position and nothing reaches it
(`sitl_sim.harness.fast_mission.replay_aircraft_starts` replays a real-time run's).

The planners get no wall-time budget (their clock is the simulated time), so a mission
is a pure function of the scenario, the options and the seed. UNIX times in the
messages are ``FAST_EPOCH_UNIX_S + t``.

`sitl_sim.harness.fast_mission.run_fast` flies a whole mission in a `FastWorld`.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from protocol import recording as rec
from protocol.airspace import Airspace
from protocol.errors import ProtocolError
from protocol.mavlink_commands import companion_heartbeat, mavlink2
from protocol.messages import CompanionReport, TruthSample, decode_as, encode
from protocol.scenario import Scenario
from sitl_sim.harness.diagnostics import ReportLog
from sitl_sim.harness.fault_plan import FaultPlan

__all__ = ["FAST_EPOCH_UNIX_S", "TELEMETRY_TYPES", "FastWorld"]

log = logging.getLogger(__name__)

FAST_EPOCH_UNIX_S = 1.7e9  # UNIX time of mission time 0 in fast time (any fixed value)
# What a companion reads from its autopilot; the rest of the stream is not delivered.
TELEMETRY_TYPES = frozenset({"HEARTBEAT", "GLOBAL_POSITION_INT", "ATTITUDE", "VFR_HUD",
                             "COMMAND_ACK", "STATUSTEXT", "PARAM_VALUE", "WIND",
                             "MISSION_COUNT", "MISSION_REQUEST", "MISSION_REQUEST_INT",
                             "MISSION_ITEM_INT", "MISSION_ACK"})
_GCS_SYSTEM, _GCS_COMPONENT = 255, 190  # a ground station's MAVLink ids
# Kinds a companion's telemetry snapshot keeps only the latest of (`_Uav.pending`).
_LATEST_ONLY = frozenset({"GLOBAL_POSITION_INT", "ATTITUDE", "VFR_HUD"})
_UNREAD_STREAMS = ("SYS_STATUS", "GPS_RAW_INT", "HOME_POSITION", "EXTENDED_SYS_STATE")
_EPS_S = 1e-9
_MONITOR_RATE_HZ = 10.0  # the telemetry rate the companions ask for
_EXCHANGE_MAX = 10_000  # messages of one exchange at one instant (a runaway guard)


class _FastRecord:
    """One companion's flight record in fast time: the events written in order, inline
    (`protocol.links.record_file.RecordFile`; no control loop to protect here)."""

    def __init__(self, file) -> None:
        self.file = file
        self._seq = 1

    def put(self, topic: str, t_s: float, fields: dict) -> None:
        self.file.write(self._seq, topic, t_s, fields)
        self._seq += 1

    def close(self) -> None:
        self.file.finish()


def _open_record(directory: Path, scenario: Scenario, policy, epoch_s: float) -> _FastRecord:
    """``DIR/companion-<id>.mcap``: the record `relay-sim replay` reads, as a daemon's."""
    from companion.core.recording import policy_json
    from protocol.links.record_file import RecordFile, record_meta, record_path

    directory.mkdir(parents=True, exist_ok=True)
    meta = record_meta(uav_id=policy.uav_id, start_s=epoch_s, scenario=scenario,
                       planner=policy.planner, rng_seed=policy.rng_seed,
                       policy=policy_json(policy), daemon={"mode": "fast"})
    return _FastRecord(RecordFile(record_path(directory / f"companion-{policy.uav_id}.mcap",
                                              policy.uav_id), meta))


class _BusSink:
    """relay-ground's sink: every payload published on its bus."""

    def __init__(self, bus) -> None:
        self.bus = bus

    def put(self, key: str, payload: bytes) -> None:
        self.bus.publish(key, payload)


def _wire(mav, msg):
    """``msg`` as the receiver sees it: packed by ``mav`` (its ids) and parsed back."""
    buf = msg.pack(mav)
    return mav.decode(bytearray(buf))


@dataclass(eq=False)
class _Uav:
    id: int
    autopilot: object  # sitl_sim.autopilot.autopilot.Autopilot
    core: object  # companion.core.CompanionCore
    ap_mav: object  # MAVLink packer with the autopilot's ids
    co_mav: object  # MAVLink packer with the companion's ids
    start_s: float = 0.0  # mission time at which the autopilot boots
    # The latest GLOBAL_POSITION_INT / ATTITUDE / VFR_HUD not yet handed over:
    # kind -> (world time produced, order, message).
    pending: dict = field(default_factory=dict)
    booted: bool = False
    arrivals_s: list[float] = field(default_factory=list)  # commands received, mission time
    reports: ReportLog | None = None  # what its companion reported (from the diag topic)
    bus: object = None  # its protocol.links.bus.InMemoryBus
    loss_rng: object = None  # the FaultPlan's message loss draws
    cycle: object = None  # its companion.core.ControlCycle
    token: object = None  # its liveliness token
    inbox: list = field(default_factory=list)  # (kind, key, payload) not yet read
    outgoing: list = field(default_factory=list)  # MAVLink to the autopilot this instant
    cycle_wall_s: list[float] = field(default_factory=list)  # wall time of every tick
    record: object = None  # its _FastRecord (relay-sim fast --record)


class FastWorld:
    """Ground traffic, autopilots and companions of one scenario, stepped in fast time."""

    def __init__(self, scenario: Scenario, *, seed: int = 0, planner: str = "ga",
                 city=None, obstruction=None, fleet_name: str | None = None,
                 aircraft_start_s: float | Mapping[int, float] = 0.0,
                 score_airspace: Airspace | None = None,
                 autopilot: str = "ardupilot", faults: FaultPlan | None = None,
                 record_dir: Path | None = None, plan_threads: int = 1,
                 plan_processes: int = 0) -> None:
        from companion.comms.obstruction import Obstruction
        from companion.core import CompanionCore, ControlCycle, CorePolicy, RecordingCore
        from protocol import keys
        from protocol.buildings import load_city
        from protocol.links.bus import InMemoryNetwork
        from sitl_sim.autopilot import AutopilotConfig, make_autopilot
        from sitl_sim.ground.publisher import GroundPublisher
        from sitl_sim.ground.traffic import Traffic
        from sitl_sim.harness.airspace_monitor import AirspaceMonitor
        from sitl_sim.harness.mission import planner_seed
        from sitl_sim.harness.recorder import MissionRecorder

        if not scenario.uavs:
            raise ProtocolError(scenario.source, "the scenario has no UAVs to fly")
        if not scenario.ground:
            raise ProtocolError(scenario.source, "the scenario has no ground vehicles")
        starts = _aircraft_starts(aircraft_start_s, [u.id for u in scenario.uavs])
        self.scenario = scenario
        self.seed = int(seed)
        self.planner = planner
        self.fleet_name = fleet_name or keys.DEFAULT_FLEET
        self.period_s = float(scenario.planner.control_period_s)
        self.rate_hz = float(scenario.sitl.rate_hz)
        self.city = city if city is not None else load_city(scenario)
        self.obstruction = obstruction if obstruction is not None else Obstruction(self.city)
        self.epoch_s = FAST_EPOCH_UNIX_S
        self.t_s = 0.0  # simulated mission time
        self.aircraft_start_s = starts  # UAV id -> mission time its autopilot boots
        self.k = 0  # next control period
        self.autopilot = autopilot  # "ardupilot" | "px4"

        self.faults = faults if faults is not None else FaultPlan()
        self.lost_at_period: int | None = None  # when the FaultPlan's UAV was lost
        self.fault_counts: dict[str, int] = {}  # fixes/plans delivered and dropped
        # The shipped in-memory Bus: each companion, relay-ground and the harness have
        # their own, on one network, as the processes of a real-time run share a router.
        self.network = InMemoryNetwork()
        self.bus = self.network.bus()  # the harness's: truth and the diag topic
        self.bus.subscribe(keys.truth_ground_all(self.fleet_name), self._on_truth)
        self.bus.subscribe(keys.uav_diag_all(self.fleet_name), self._on_diag)
        self.traffic = Traffic.from_scenario(scenario, np.random.default_rng(self.seed))
        self.sink = _BusSink(self.network.bus())
        self.publisher = GroundPublisher(self.traffic, self.sink, scenario.origin,
                                         fleet=self.fleet_name,
                                         truth_rate_hz=1.0 / self.period_s,
                                         epoch_unix_s=self.epoch_s)
        self.ground_ids = [g.id for g in scenario.ground]
        self._ground_index = {gid: i for i, gid in enumerate(self.ground_ids)}
        self.truth_m = np.array([g.position_m for g in scenario.ground], dtype=np.float64)
        self._records_before: list = []  # the records before a UAV loss
        self.recorder = MissionRecorder(len(scenario.uavs), len(scenario.ground),
                                        scenario.radio, self.obstruction,
                                        scenario.desired_weight)
        # Safety from the true positions at the telemetry rate (10 Hz): the scenario's
        # airspace, or separation alone (the 50 m / 15 m) when it has none.
        scored = score_airspace or scenario.airspace or Airspace()
        self.airspace_monitor = AirspaceMonitor(scored, tuple(u.id for u in scenario.uavs))
        self._monitor_every = max(1, int(round(self.rate_hz / _MONITOR_RATE_HZ)))
        # plan_processes > 0 or plan_threads > 1: the period's plans off the main loop
        # (sitl_sim.harness.plan_pool), collected before the next tick; the records are
        # the same either way. The worker processes start here, once the world's
        # obstruction model and numba are loaded, so that forked workers have both.
        if plan_processes and plan_threads != 1:
            raise ProtocolError("plan_processes", "plans go to worker processes or to "
                                                  "threads, not both")
        if (plan_processes or plan_threads != 1) and self.faults.loss_prob > 0.0:
            # Losses are drawn in delivery order, which a pool changes (`_collect`).
            raise ProtocolError("faults", "message loss needs the plans inline")
        self.plan_runner = None
        if plan_processes:
            from sitl_sim.harness.plan_pool import ProcessRunner

            self.plan_runner = ProcessRunner(plan_processes, scenario, planner,
                                             self.obstruction)
        elif plan_threads != 1:
            from sitl_sim.harness.plan_pool import PooledRunner

            self.plan_runner = PooledRunner(plan_threads)
        self._collect_at: float | None = None  # UNIX time of the plans still out
        self.uavs: list[_Uav] = []
        for u in scenario.uavs:
            ap = make_autopilot(AutopilotConfig.from_scenario(scenario, u.id,
                                                              profile=autopilot))
            policy = CorePolicy(uav_id=u.id, fleet=self.fleet_name, planner=planner,
                                seed=planner_seed(self.seed, u.id), autopilot=autopilot)
            record = None if record_dir is None else _open_record(
                Path(record_dir), scenario, policy, self.epoch_s)
            kwargs = dict(rng=np.random.default_rng(policy.seed), obstruction=self.obstruction,
                          start_s=self.epoch_s)
            core = CompanionCore(scenario, policy, **kwargs) if record is None else \
                RecordingCore(scenario, policy, sink=record.put, **kwargs)
            ap_mav = mavlink2.MAVLink(None, srcSystem=u.id, srcComponent=ap.component_id)
            co_mav = mavlink2.MAVLink(None, srcSystem=u.id,
                                      srcComponent=policy.source_component)
            uav = _Uav(u.id, ap, core, ap_mav, co_mav, starts[u.id], reports=ReportLog(u.id),
                       bus=self.network.bus(), loss_rng=self.faults.loss_rng(u.id),
                       record=record)
            uav.cycle = ControlCycle(core, self.plan_runner, send=uav.outgoing.append,
                                     publish=self._publisher(uav), report=self._reporter(uav))
            self._wire_companion(uav)
            self.uavs.append(uav)
        self._all_uavs = list(self.uavs)  # a lost UAV's record is closed too
        self._gcs_mav = mavlink2.MAVLink(None, srcSystem=_GCS_SYSTEM, srcComponent=_GCS_COMPONENT)
        self._order = 0  # production order of pending telemetry
        for uav in self.uavs:  # as each service does once it has subscribed
            uav.token = uav.bus.declare_token(uav.core.token_key)
        self._next_heartbeat_s = 0.0
        for uav in self.uavs:
            if uav.start_s == 0.0:
                self._boot(uav, 0.0)
        self.heartbeat_period_s = float(self.uavs[0].core.policy.heartbeat_period_s)
        cfg = self.uavs[0].core.policy
        # PX4 setpoints stream between the ticks; ArduPlane gets one command per tick.
        self.command_period_s = 1.0 / cfg.setpoint_rate_hz if autopilot == "px4" else \
            self.period_s

    # -- the bus ---------------------------------------------------------------------
    def _wire_companion(self, uav: _Uav) -> None:
        """The service's subscriptions: inputs wait in the companion's inbox until it
        next reads them (`_drain`); liveliness events reach its core at once."""
        subs = uav.core.subscriptions
        for kind in ("fix", "plan", "state"):
            uav.bus.subscribe(subs[kind], lambda k, p, kind=kind, q=uav.inbox:
                              q.append((kind, k, p)))
        uav.bus.subscribe_liveliness(
            subs["alive"], lambda k, alive, core=uav.core:
            core.on_peer_liveliness(k, alive, self.epoch_s + self.t_s), history=True)

    def _publisher(self, uav: _Uav):
        """The companion's publish: on its bus, and into its flight record if it keeps
        one (as the service records what it publishes)."""
        if uav.record is None:
            return uav.bus.publish

        def publish(key: str, payload: bytes) -> None:
            uav.bus.publish(key, payload)
            uav.record.put(rec.ZENOH_OUT, self.epoch_s + self.t_s,
                           {"key": key, "payload": payload, "ok": True})
        return publish

    def _reporter(self, uav: _Uav):
        publish = self._publisher(uav)

        def report(tick: int) -> None:
            publish(uav.core.diag_key, encode(uav.core.report(self.epoch_s + self.t_s, tick)))
        return report

    def _on_truth(self, key: str, payload: bytes) -> None:
        sample = decode_as(TruthSample, payload)
        self.truth_m[self._ground_index[sample.id]] = sample.position_m

    def _on_diag(self, key: str, payload: bytes) -> None:
        report = decode_as(CompanionReport, payload)
        for uav in self.uavs:
            if uav.id == report.uav_id:
                uav.reports.add(report)

    def _drain(self, uav: _Uav, now_s: float) -> None:
        """Hand the companion what waits in its inbox, in arrival order; the FaultPlan
        loses each fix and each peer's plan with its probability (its own echoed plans
        are local and never lost)."""
        items, uav.inbox[:] = list(uav.inbox), []
        core = uav.core
        for kind, key, payload in items:
            if kind == "state":
                core.on_peer_state(key, payload, now_s)
                continue
            if uav.loss_rng is not None and not (kind == "plan" and key == core.plan_key):
                outcome = "lost" if self.faults.lost(uav.loss_rng) else "delivered"
                name = f"{'fixes' if kind == 'fix' else 'plans'}_" + (
                    "dropped" if outcome == "lost" else "delivered")
                self.fault_counts[name] = self.fault_counts.get(name, 0) + 1
                if outcome == "lost":
                    continue
            if kind == "fix":
                core.on_fix(key, payload, now_s)
            else:
                core.on_peer_plan(key, payload, now_s)

    def _boot(self, uav: _Uav, t_s: float) -> None:
        uav.booted = True
        self._deliver(uav, uav.autopilot.startup(), t_s)

    def _deliver(self, uav: _Uav, outgoing, t_s: float) -> None:
        """Telemetry to the companion; after a HEARTBEAT or a reply, what its link
        supervision asks for at once (GUIDED, stream rates), as the service polls after
        every read of its link."""
        if self._to_companion(uav, outgoing, t_s):
            self._exchange(uav, [], t_s)

    def _exchange(self, uav: _Uav, messages, t_s: float) -> None:
        """``messages`` to the autopilot, and the conversation that follows at ``t_s``:
        after every reply the companion polls (as the service does after every read)
        and what it asks goes out too, until neither side has more to say."""
        queue = list(messages)
        poll = not queue
        for _ in range(_EXCHANGE_MAX):
            if poll:
                self._flush(uav)
                queue += uav.core.poll(self.epoch_s + t_s)
                poll = False
            if not queue:
                return
            poll = self._to_autopilot(uav, queue.pop(0), t_s)
        raise RuntimeError(f"UAV {uav.id}: the companion and its autopilot did not stop "
                           f"talking at t = {t_s:.3f} s")

    # -- links -----------------------------------------------------------------------
    def _to_companion(self, uav: _Uav, outgoing, t_s: float) -> bool:
        """Hand ``outgoing`` to the companion; True if it held more than position,
        attitude and speed (which wait in ``pending``, see `_flush`)."""
        urgent = False
        for item in outgoing:
            kind = item.msg.get_type()
            if kind in _LATEST_ONLY:
                self._order += 1
                uav.pending[kind] = (t_s, self._order, item.msg)
            elif kind in TELEMETRY_TYPES:
                self._flush(uav)
                uav.core.on_telemetry(_wire(uav.ap_mav, item.msg), self.epoch_s + t_s)
                urgent = True
        return urgent

    def _flush(self, uav: _Uav) -> None:
        """Hand over the pending telemetry, in the order it was produced, with the time
        it was produced. The companion's snapshot keeps only the latest position,
        attitude and speed, and is read only when it polls or ticks, which is always
        after a flush, so it reads exactly what it would have after every message."""
        items = sorted(uav.pending.values(), key=lambda x: (x[0], x[1]))
        uav.pending.clear()
        for t_s, _, msg in items:
            uav.core.on_telemetry(_wire(uav.ap_mav, msg), self.epoch_s + t_s)

    def _to_autopilot(self, uav: _Uav, msg, t_s: float, *, recorded: bool = True) -> bool:
        """One message to the autopilot; True if its replies want the companion to poll.
        ``recorded``: into the companion's flight record (not its heartbeat, which the
        daemon's link sends on its own)."""
        if recorded and uav.record is not None:
            # Packed as sent; a datagram nobody hears is packed aside, so that recording
            # changes no sequence number the autopilot sees.
            mav = uav.co_mav if uav.booted else mavlink2.MAVLink(
                None, srcSystem=uav.co_mav.srcSystem, srcComponent=uav.co_mav.srcComponent)
            uav.record.put(rec.MAVLINK_OUT, self.epoch_s + t_s, {
                "msg": msg.get_type(), "frame": bytes(msg.pack(mav)), "ok": uav.booted})
        if not uav.booted:
            return False  # nobody listens yet: the datagram is lost, as over UDP
        wire = _wire(uav.co_mav, msg) if uav.record is None or not recorded else \
            uav.co_mav.decode(bytearray(msg.get_msgbuf()))
        replies = uav.autopilot.handle(wire)
        kind = wire.get_type()
        if kind == "SET_ATTITUDE_TARGET":
            uav.arrivals_s.append(t_s)
        urgent = self._to_companion(uav, replies, t_s)
        if kind == "COMMAND_LONG" and wire.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._telemetry_plan(uav)
        return urgent

    def _telemetry_plan(self, uav: _Uav) -> None:
        """Switch off the streams no companion reads, as a ground station would."""
        from protocol.mavlink_commands import set_message_interval

        for name in _UNREAD_STREAMS:
            mid = getattr(mavlink2, f"MAVLINK_MSG_ID_{name}")
            cmd = set_message_interval(mid, 0.0, target_system=uav.id,
                                       target_component=uav.autopilot.component_id)
            uav.autopilot.handle(_wire(self._gcs_mav, cmd))  # its COMMAND_ACK is the GCS's

    # -- one control period ------------------------------------------------------------
    def _ground_until(self, t_s: float) -> None:
        self.publisher.publish_until(t_s)  # truth to the harness, fixes to the inboxes
        now = self.epoch_s + t_s
        for uav in self.uavs:
            self._drain(uav, now)

    def step(self):
        """Run control period k; returns its `PeriodRecord`."""
        t = self.k * self.period_s
        now = self.epoch_s + t
        if self._collect_at is not None:  # the states the last ticks published, as of then
            for uav in self.uavs:
                self._drain(uav, self._collect_at)
        self._apply_uav_loss()
        self._ground_until(t)
        rec = self.recorder.record(t, np.array([u.autopilot.state.pos_enu_m for u in self.uavs]),
                                   self.truth_m)
        self._collect()
        if t + _EPS_S >= self._next_heartbeat_s:
            for uav in self.uavs:
                self._to_autopilot(uav, companion_heartbeat(), t, recorded=False)
            self._next_heartbeat_s += self.heartbeat_period_s
        for uav in self.uavs:  # the service's loop: poll, then the tick (ControlCycle)
            wall0 = time.perf_counter()
            self._flush(uav)
            uav.outgoing[:] = uav.core.poll(now)
            uav.cycle.tick(now, self.k)
            uav.cycle_wall_s.append(time.perf_counter() - wall0)
            self._exchange(uav, uav.outgoing, t)
            uav.outgoing[:] = []
        if self.plan_runner is None:
            for uav in self.uavs:  # the plans and states published, read before the next tick
                self._drain(uav, now)
        else:  # the pool's plans are solved while the aircraft fly (`_collect`)
            self._collect_at = now
        self._fly(t, t + self.period_s)
        self.k += 1
        self.t_s = self.k * self.period_s
        return rec

    def _collect(self) -> None:
        """The pool's plans of the last period, collected in UAV order, and what they
        published read as of its tick. It runs after this period's fixes and the
        recorder, just before the ticks, so the plans are solved while the aircraft fly,
        the traffic moves and the fixes are read (the peers' states are read before the
        fixes, as inline). A companion's tracker and its peer table are apart, so the
        records are those of the inline order (tests/sitl_sim/test_fast_time.py)."""
        if self._collect_at is None:
            return
        planning = [u for u in self.uavs if u.cycle.planning]
        # Each plan is collected as soon as it is in, while the later ones are solved.
        for uav, wall_s in zip(planning, self.plan_runner.settled(), strict=True):
            uav.cycle_wall_s[-1] += wall_s
            uav.cycle.collect()
        for uav in self.uavs:
            self._drain(uav, self._collect_at)
        self._collect_at = None

    def finish(self) -> None:
        """End the mission: the last plans collected, every companion's last report, as
        at its shutdown, and its flight record closed."""
        self._collect()
        now = self.epoch_s + self.t_s
        if self.plan_runner is not None:
            self.plan_runner.shutdown()
        for uav in self.uavs:
            self._publisher(uav)(uav.core.diag_key, encode(
                uav.core.report(now, max(0, self.k - 1), final=True)))
        for uav in self._all_uavs:
            if uav.record is not None:
                uav.record.close()

    @property
    def records(self) -> list:
        """Every period's record, across a UAV loss."""
        return [*self._records_before, *self.recorder.records]

    def _apply_uav_loss(self) -> None:
        """The FaultPlan's UAV loss: the first UAV stops for good (its token stays, as a
        crashed aircraft's session lingers; its peers drop it when its plans stop)."""
        at_s = self.faults.uav_lost_at_s
        if at_s is None or self.lost_at_period is not None or self.t_s + 1e-9 < at_s:
            return
        from sitl_sim.harness.recorder import MissionRecorder

        self._collect()  # the lost UAV's last plan is collected with its peers'
        gone = self.uavs.pop(0)
        log.info("UAV %d lost at t = %.1f s", gone.id, self.t_s)
        self._records_before += self.recorder.records
        sc = self.scenario
        self.recorder = MissionRecorder(len(self.uavs), len(sc.ground), sc.radio,
                                        self.obstruction, sc.desired_weight)
        self.lost_at_period = self.k

    def _fly(self, t0: float, t1: float) -> None:
        """Step the world's physics grid over (t0, t1]; each autopilot runs on its own
        clock, ``t - start_s``, and what it sends arrives at world time t."""
        n = int(round((t1 - t0) * self.rate_hz))
        k0 = int(round(t0 * self.rate_hz))
        for j in range(1, n + 1):
            t = (k0 + j) / self.rate_hz
            for uav in self.uavs:
                if not uav.booted:
                    if t + _EPS_S < uav.start_s:
                        continue
                    self._boot(uav, t)
                self._deliver(uav, uav.autopilot.advance(t - uav.start_s), t)
                if uav.core.next_setpoint_s <= self.epoch_s + t + _EPS_S:  # PX4's stream
                    self._exchange(uav, [], t)
            if (k0 + j) % self._monitor_every == 0:
                self.airspace_monitor.observe(
                    t, np.array([u.autopilot.state.pos_enu_m for u in self.uavs]),
                    tuple(u.id for u in self.uavs))


def _aircraft_starts(value: float | Mapping[int, float], uav_ids: list[int]
                     ) -> dict[int, float]:
    starts = dict(value) if isinstance(value, Mapping) else {i: value for i in uav_ids}
    missing = sorted(set(uav_ids) - set(starts))
    if missing:
        raise ProtocolError("aircraft_start_s", f"no start time for UAVs {missing}")
    out = {}
    for i in uav_ids:
        x = starts[i]
        if isinstance(x, bool) or not isinstance(x, int | float) or not (
                math.isfinite(x) and x >= 0):
            raise ProtocolError(f"aircraft_start_s[{i}]", f"must be a finite number >= 0, "
                                                          f"got {x!r}")
        out[i] = float(x)
    return out
