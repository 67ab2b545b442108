"""A whole mission over localhost, as real processes (`relay-sim run`,
`sitl_sim.harness.run_cmd`, is its command line).

Theory of operation. `LiveMission(config).run()` does ``startup()``, ``main_loop()`` and
``shutdown()``, the shape of every service in this project:

startup
    an embedded Zenoh router in this process (`sitl_sim.harness.router`; or the external
    routers of ``--zenoh-router``), the recorder's own Zenoh client (a
    `protocol.links.bus.ZenohBus`) and UDP sockets, then the children, each the console
    script a user would type, logging to ``DIR/logs/<name>.log``:

    - one ``relay-companion --autopilot A`` per UAV (Zenoh client of a router; with
      several routers the companions are dealt round-robin across them), listening for
      its autopilot on a free UDP port;
    - once every companion's liveliness token is up (it declares it after its planner
      has warmed up) or ``token_wait_s`` has passed, ``relay-ground`` with the mission
      seed and its truth rate set to 1 / T_s; its first truth epoch is mission time 0;
    - then one ``relay-sitl --profile A`` per UAV (A: ``--autopilot``, ardupilot or
      px4), with ``--link udpout`` to its companion, a SECOND
      ``--link udpout`` to the recorder, and ``--tlog DIR/uav<N>.tlog``. So every
      companion has ground tracks by the time its aircraft talks to it, as in fast
      time; the aircraft boot a fraction of a second after mission time 0 (measured
      from their first GLOBAL_POSITION_INT and reported as ``aircraft_start_s``), and a
      UAV counts at its start position until then.

main loop
    the recorder (`sitl_sim.harness.live` feeding `sitl_sim.harness.recorder`) scores
    the TRUE network every control period: the ground truth of epoch k is mission time
    k T_s, and the UAV positions are interpolated at the epoch's UNIX stamp. A progress
    line goes to stderr. The mission ends after ``duration_s`` of mission time, on
    SIGINT / SIGTERM (a second one forces the exit) or if the ground publisher or every
    SITL dies.

shutdown
    every child is stopped (SIGINT, then SIGTERM / SIGKILL after a grace period;
    `sitl_sim.harness.processes`) and its exit code recorded; the SET_ATTITUDE_TARGET
    arrivals in each tlog give commands_sent, the largest gap and the period jitter;
    each companion's CompanionReports on its diag key, the last one sent at its
    shutdown, give its diagnostics: counters, peers used, link state
    (`sitl_sim.harness.diagnostics`); summary.json, timeseries.csv and the plots go to
    DIR (`sitl_sim.harness.mission`).

``on_period(mission, record)`` (optional) is called after every recorded period, for
experiments and tests that act on a running mission (e.g. kill a companion).
"""

from __future__ import annotations

import logging
import math
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from protocol import keys
from protocol.errors import ProtocolError
from sitl_sim.harness.diagnostics import ReportLog
from sitl_sim.harness.mission import planner_seed

if TYPE_CHECKING:
    from sitl_sim.harness.mission import MissionResult
    from sitl_sim.harness.recorder import PeriodRecord

__all__ = ["RunConfig", "LiveMission", "run_mission", "SET_ATTITUDE_TARGET_ID"]

log = logging.getLogger(__name__)

SET_ATTITUDE_TARGET_ID = 82  # MAVLink message id
_MONITOR_PERIOD_S = 0.1  # the true positions are scored at the telemetry rate
_POSITION_WAIT_S = 0.3  # how long an epoch waits for telemetry past its stamp
_PROGRESS_EVERY_S = 1.0
_PROGRESS_EVERY_S_NO_TTY = 10.0
_FINAL_REPORT_WAIT_S = 2.0  # after the children stopped, the longest wait for their last reports


@dataclass(frozen=True)
class RunConfig:
    scenario_path: Path
    out_dir: Path
    duration_s: float = 60.0
    seed: int = 0
    planner: str = "ga"
    autopilot: str = "ardupilot"  # relay-sitl --profile and relay-companion --autopilot
    fleet: str = keys.DEFAULT_FLEET
    zenoh_routers: tuple[str, ...] = ()  # external routers; empty: an embedded one
    companion_args: tuple[str, ...] = ()  # extra flags for every relay-companion
    record: bool = True  # relay-companion --record DIR/companion-<N>.mcap (flight records)
    token_wait_s: float = 60.0  # longest wait for the companions' tokens
    startup_timeout_s: float = 90.0  # from start until the first truth epoch
    grace_s: float = 5.0  # SIGINT -> SIGTERM
    progress: bool = True
    plots: bool = True

    def __post_init__(self) -> None:
        from sitl_sim.harness.mission import AUTOPILOT_CHOICES, PLANNER_CHOICES
        from sitl_sim.harness.router import check_endpoint

        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ProtocolError("--duration", f"must be a finite number > 0, got "
                                              f"{self.duration_s!r}")
        if self.planner not in PLANNER_CHOICES:
            raise ProtocolError("--planner", f"must be one of {list(PLANNER_CHOICES)}, got "
                                             f"{self.planner!r}")
        if self.autopilot not in AUTOPILOT_CHOICES:
            raise ProtocolError("--autopilot", f"must be one of {list(AUTOPILOT_CHOICES)}, "
                                               f"got {self.autopilot!r}")
        keys.check_name(self.fleet, "--fleet")
        for ep in self.zenoh_routers:
            check_endpoint(ep)
        for name in ("token_wait_s", "startup_timeout_s", "grace_s"):
            value = getattr(self, name)
            if not value >= 0:
                raise ValueError(f"{name}: must be >= 0, got {value!r}")


class LiveMission:
    """One real-time mission: router, children, recorder, outputs."""

    def __init__(self, config: RunConfig,
                 on_period: Callable[[LiveMission, PeriodRecord], None] | None = None) -> None:
        self.config = config
        self.on_period = on_period
        self.should_exit = False
        self.force_exit = False
        self.scenario = None
        self.routers: list = []
        self.endpoints: list[str] = []
        self.bus = None  # the recorder's own Zenoh client
        self.truth = None
        self.aircraft = None
        self.processes = None
        self.recorder = None
        self.airspace_monitor = None
        self._monitor_next_unix_s: float | None = None
        self.city = None
        self.epoch0_unix_s: float | None = None  # UNIX time of mission time 0
        self.t_s = -math.inf  # mission time of the latest recorded period
        self.end_reason = ""
        self.events: list[dict[str, Any]] = []  # notable moments, mission clock
        self._pending: list = []  # truth epochs waiting for telemetry
        self._tlog_followers: dict = {}
        self._live_commands: dict[int, int] = {}
        self._t_start = time.monotonic()
        self._next_progress = 0.0
        self._uav_ports: dict[int, int] = {}

    # -- lifecycle -------------------------------------------------------------------
    def run(self) -> MissionResult:
        self._install_signal_handlers()
        try:
            self.startup()
            self.main_loop()
        finally:
            result = self.shutdown()
        return result

    def startup(self) -> None:
        from companion.comms.obstruction import Obstruction
        from protocol.buildings import load_city
        from protocol.links.bus import BusError, ZenohBus
        from protocol.scenario import load_scenario
        from sitl_sim.harness.live import AircraftListener, TruthFollower
        from sitl_sim.harness.processes import ChildSpec, ProcessGroup, console_script
        from sitl_sim.harness.recorder import MissionRecorder
        from sitl_sim.harness.router import (
            EmbeddedRouter,
            client_config_json5,
            free_udp_port,
            session_config,
        )
        from sitl_sim.harness.tlog import TlogFollower

        cfg = self.config
        self._t_start = time.monotonic()
        self.scenario = sc = load_scenario(cfg.scenario_path)
        if not sc.uavs:
            raise ProtocolError(str(cfg.scenario_path), "the scenario has no UAVs to fly")
        if not sc.ground:
            raise ProtocolError(str(cfg.scenario_path), "the scenario has no ground vehicles")
        self.city = load_city(sc)
        self.recorder = MissionRecorder(len(sc.uavs), len(sc.ground), sc.radio,
                                        Obstruction(self.city), sc.desired_weight)
        from protocol.airspace import Airspace
        from sitl_sim.harness.airspace_monitor import AirspaceMonitor

        self.airspace_monitor = AirspaceMonitor(sc.airspace or Airspace(),
                                                tuple(u.id for u in sc.uavs))
        # Load (or compile) the network kernels now, not while the aircraft talk.
        self.recorder.evaluate(np.array([u.position_m for u in sc.uavs]),
                               np.array([g.position_m for g in sc.ground]))
        out = cfg.out_dir
        (out / "logs").mkdir(parents=True, exist_ok=True)

        if cfg.zenoh_routers:
            self.endpoints = list(cfg.zenoh_routers)
        else:
            router = EmbeddedRouter().open()
            self.routers.append(router)
            self.endpoints = [router.endpoint]
        client_cfgs = []
        for i, ep in enumerate(self.endpoints):
            path = out / f"zenoh-client-{i}.json5"
            path.write_text(client_config_json5([ep]), encoding="utf-8")
            client_cfgs.append(path)
        try:
            self.bus = ZenohBus(session_config("client", connect=[self.endpoints[0]]))
        except BusError as exc:
            raise ProtocolError("zenoh", f"cannot reach router {self.endpoints[0]}: "
                                         f"{exc.message}") from None
        self.truth = TruthFollower(self.bus, [g.id for g in sc.ground], cfg.fleet)
        self.aircraft = AircraftListener([u.id for u in sc.uavs], sc.origin)
        self.processes = ProcessGroup(out / "logs", grace_s=cfg.grace_s)
        scenario_arg = str(Path(cfg.scenario_path).resolve())
        companion = console_script("relay-companion")
        for i, u in enumerate(sc.uavs):
            port = free_udp_port()
            self._uav_ports[u.id] = port
            self.processes.start(ChildSpec(f"companion-{u.id}", (
                companion, "--scenario", scenario_arg, "--uav-id", str(u.id),
                "--mavlink", f"udpin:127.0.0.1:{port}", "--fleet", cfg.fleet,
                "--zenoh-config", str(client_cfgs[i % len(client_cfgs)]),
                "--planner", cfg.planner, "--seed", str(planner_seed(cfg.seed, u.id)),
                "--autopilot", cfg.autopilot, *cfg.companion_args,
                *(("--record", str(out / f"companion-{u.id}.mcap")) if cfg.record else ()))))
        self._wait_for_tokens()

        self.processes.start(ChildSpec("ground", (
            console_script("relay-ground"), "--scenario", scenario_arg, "--fleet", cfg.fleet,
            "--zenoh-config", str(client_cfgs[0]), "--seed", str(cfg.seed),
            "--truth-rate-hz", repr(1.0 / sc.planner.control_period_s))))
        self._wait_for_truth()
        sitl = console_script("relay-sitl")
        for u in sc.uavs:
            tlog = out / f"uav{u.id}.tlog"
            self.processes.start(ChildSpec(f"sitl-{u.id}", (
                sitl, "--scenario", scenario_arg, "--uav-id", str(u.id),
                "--profile", cfg.autopilot,
                "--link", f"udpout:127.0.0.1:{self._uav_ports[u.id]}",
                "--link", self.aircraft.link_url(u.id), "--tlog", str(tlog), "-v")))
            self._tlog_followers[u.id] = TlogFollower(tlog)
        self._event("aircraft started", t_s=self.to_mission_time(time.time()))

    def _wait_for_truth(self) -> None:
        """Wait for relay-ground's first truth epoch: it fixes mission time 0."""
        period = self.scenario.planner.control_period_s
        deadline = time.monotonic() + self.config.startup_timeout_s
        while not self.should_exit and self.epoch0_unix_s is None:
            self._pending.extend(self.truth.poll())
            if self._pending:
                first = self._pending[0]
                self.epoch0_unix_s = first.stamp_s - first.seq * period
                self._event("mission time 0 (first ground truth)", t_s=0.0)
                return
            if self.processes.get("ground").poll() is not None:
                raise ProtocolError("relay-ground", f"exited during start-up; see "
                                    f"{self.config.out_dir / 'logs' / 'ground.log'}")
            if time.monotonic() > deadline:
                raise ProtocolError("relay-ground", f"no ground truth after "
                                    f"{self.config.startup_timeout_s:.0f} s; see "
                                    f"{self.config.out_dir / 'logs'}")
            time.sleep(0.005)

    def _wait_for_tokens(self) -> None:
        ids = {u.id for u in self.scenario.uavs}
        deadline = time.monotonic() + self.config.token_wait_s
        while not self.should_exit and time.monotonic() < deadline:
            self.truth.poll()
            if all(self.truth.alive.get(i) for i in ids):
                log.info("all %d companions are on the bus after %.1f s", len(ids),
                         time.monotonic() - self._t_start)
                return
            dead = [c.name for c in self.processes.exited()]
            if dead:
                raise ProtocolError("relay-companion", f"{dead} exited during start-up; see "
                                    f"{self.config.out_dir / 'logs'}")
            time.sleep(0.05)
        missing = sorted(i for i in ids if not self.truth.alive.get(i))
        if missing:
            log.warning("no liveliness token from companions %s after %.0f s; starting the "
                        "aircraft anyway", missing, self.config.token_wait_s)

    def main_loop(self) -> None:
        cfg = self.config
        sc = self.scenario
        period = sc.planner.control_period_s
        n_periods = max(1, int(math.floor(cfg.duration_s / period + 1e-9)))
        while not self.should_exit:
            self.aircraft.wait(0.02)
            self.aircraft.poll()
            self._pending.extend(self.truth.poll())
            self._record_ready(period, n_periods)
            self._monitor_ready()
            if len(self.recorder.records) >= n_periods:
                self.end_reason = "duration"
                break
            if self._children_failed():
                break
            self._progress(n_periods * period)
        if self.should_exit and not self.end_reason:
            self.end_reason = "interrupted"
        self._progress(n_periods * period, final=True)

    def _record_ready(self, period: float, n_periods: int) -> None:
        uav_ids = [u.id for u in self.scenario.uavs]
        now_unix = time.time()
        while self._pending and len(self.recorder.records) < n_periods:
            epoch = self._pending[0]
            covered = all((self.aircraft.telemetry(i).position_stamp_s or -math.inf)
                          >= epoch.stamp_s for i in uav_ids)
            if not covered and now_unix - epoch.stamp_s < _POSITION_WAIT_S:
                return
            self._pending.pop(0)
            uav_pos = [self._uav_position(u, epoch.stamp_s) for u in self.scenario.uavs]
            t = epoch.seq * period
            if t <= self.t_s:
                continue
            rec = self.recorder.record(t, np.array(uav_pos), epoch.positions_m)
            self.t_s = t
            if self.on_period is not None:
                self.on_period(self, rec)

    def _monitor_ready(self) -> None:
        """Score the true positions at the telemetry rate (10 Hz), up to the oldest
        UAV's latest position, interpolated between receptions."""
        if self.epoch0_unix_s is None or not self.recorder.records:
            return
        latest = [self.aircraft.telemetry(u.id).position_stamp_s for u in self.scenario.uavs]
        if any(t is None for t in latest):
            return
        ready = min(latest)
        nxt = self._monitor_next_unix_s
        if nxt is None:
            nxt = self.epoch0_unix_s
        while nxt <= ready:
            pos = [self._uav_position(u, nxt) for u in self.scenario.uavs]
            self.airspace_monitor.observe(self.to_mission_time(nxt), np.array(pos))
            nxt += _MONITOR_PERIOD_S
        self._monitor_next_unix_s = nxt

    def _uav_position(self, uav, unix_s: float) -> np.ndarray:
        """Where UAV ``uav`` was at ``unix_s``: its start position until its autopilot
        booted (and until its first telemetry), its telemetry after."""
        boot = self.aircraft.boot_unix_s(uav.id)
        pos = self.aircraft.position_at(uav.id, unix_s)
        if pos is None or boot is None or unix_s < boot:
            return np.asarray(uav.position_m, dtype=np.float64)
        return pos

    def _children_failed(self) -> bool:
        exited = {c.name: c.returncode for c in self.processes.exited()}
        if "ground" in exited:
            self.end_reason = f"relay-ground exited with {exited['ground']}"
            log.error("%s", self.end_reason)
            return True
        sitls = [f"sitl-{u.id}" for u in self.scenario.uavs]
        if all(s in exited for s in sitls):
            self.end_reason = "every relay-sitl exited"
            log.error("%s", self.end_reason)
            return True
        return False

    def shutdown(self) -> MissionResult | None:
        from sitl_sim.harness.mission import MissionResult, format_summary, write_outputs

        codes: dict[str, int] = {}
        if self.processes is not None:
            codes = self.processes.stop_all()
        if self.truth is not None:
            self._wait_for_final_reports(codes)
            self.truth.close()
        if self.bus is not None:
            self.bus.close()
        for r in self.routers:
            r.close()
        if self.aircraft is not None:
            self.aircraft.close()
        if self.scenario is None or self.recorder is None:
            return None
        sc = self.scenario
        arrivals = {u.id: self.command_arrivals_s(u.id) for u in sc.uavs}
        result = MissionResult(
            mode="run", scenario=sc, duration_s=self.config.duration_s, seed=self.config.seed,
            planner=self.config.planner, records=list(self.recorder.records),
            command_arrivals_s=arrivals, final_network=self.recorder.last_network,
            extras=self._extras(codes), command_period_s=self.command_period_s,
            diagnostics={u.id: self.reports(u.id).diagnostics(self.epoch0_unix_s)
                         for u in sc.uavs})
        if self.recorder.records:
            summ = write_outputs(result, self.config.out_dir, self.city,
                                 plots=self.config.plots)
            if self.config.progress:
                print(format_summary(summ, self.config.out_dir), file=sys.stderr)
        else:
            log.error("no period was recorded (%s); nothing to summarise", self.end_reason)
        return result

    def _wait_for_final_reports(self, codes: dict[str, int]) -> None:
        """Take in the last report each companion that stopped cleanly sent at its
        shutdown (waiting at most ``_FINAL_REPORT_WAIT_S`` for one still on its way)."""
        ids = [u.id for u in self.scenario.uavs if codes.get(f"companion-{u.id}") == 0]
        deadline = time.monotonic() + _FINAL_REPORT_WAIT_S
        while True:
            self.truth.poll()
            missing = [i for i in ids if not self.reports(i).final]
            if not missing or time.monotonic() >= deadline:
                break
            time.sleep(0.01)
        if missing:
            log.warning("no last diagnostics from companions %s", missing)

    # -- after the run -------------------------------------------------------------------
    def to_mission_time(self, unix_s: float) -> float:
        if self.epoch0_unix_s is None:
            return math.nan
        return unix_s - self.epoch0_unix_s

    def command_arrivals_s(self, uav_id: int) -> np.ndarray:
        """Mission times at which UAV ``uav_id``'s SITL received SET_ATTITUDE_TARGET.

        relay-sitl stamps its tlog with (wall time when it was created) + (its simulated
        time), and its first record, the start-up banner, is at simulated time 0. The
        simulated time of a record is therefore its stamp minus the first stamp, and its
        mission time that plus the autopilot's boot (from its telemetry), which removes
        the SITL's own start-up time from the stamps.
        """
        from sitl_sim.harness.tlog import TlogFormatError, read_tlog

        path = self.config.out_dir / f"uav{uav_id}.tlog"
        if not path.exists() or self.epoch0_unix_s is None:
            return np.zeros(0)
        try:
            records = read_tlog(path)
        except TlogFormatError as exc:
            log.error("%s: %s", path, exc)
            return np.zeros(0)
        if not records:
            return np.zeros(0)
        boot = self.aircraft.boot_unix_s(uav_id)
        first = records[0].stamp_s

        def mission_s(stamp_s: float) -> float:
            if boot is None:
                return self.to_mission_time(stamp_s)
            return self.to_mission_time(boot) + (stamp_s - first)
        return np.array([mission_s(r.stamp_s) for r in records
                         if r.msg_id == SET_ATTITUDE_TARGET_ID])

    @property
    def command_period_s(self) -> float:
        """The expected interval between commands: one per control period (ArduPlane), or
        the companion's setpoint period (PX4, streamed between ticks)."""
        from companion.core import CorePolicy

        if self.config.autopilot == "px4":
            return 1.0 / CorePolicy.__dataclass_fields__["setpoint_rate_hz"].default
        return self.scenario.planner.control_period_s

    def mode_changes(self, uav_id: int) -> list[tuple[float, str]]:
        """(mission time, mode name) of every mode the recorder link saw UAV ``uav_id`` in."""
        from companion.autopilot.setup import profile_of

        name = profile_of(self.config.autopilot).mode_name
        return [(self.to_mission_time(m.recv_unix_s), name(m.mode_number))
                for m in self.aircraft.modes(uav_id)]

    def reports(self, uav_id: int) -> ReportLog:
        """Companion ``uav_id``'s CompanionReports so far (empty before the first)."""
        got = self.truth.reports.get(uav_id) if self.truth is not None else None
        return got if got is not None else ReportLog(uav_id)

    def _extras(self, codes: dict[str, int]) -> dict[str, Any]:
        sc = self.scenario
        extras: dict[str, Any] = {
            "end_reason": self.end_reason,
            "exit_codes": codes,
            "zenoh_routers": self.endpoints,
            "embedded_router": bool(self.routers),
            "fleet": self.config.fleet,
            "autopilot": self.config.autopilot,
            "wall_time_s": time.monotonic() - self._t_start,
            "epoch0_unix_s": self.epoch0_unix_s,
            "plans_seen": {str(k): v for k, v in sorted(self.truth.plans.items())},
            "truth_invalid_payloads": self.truth.invalid,
            "mode_changes": {str(u.id): [[round(t, 3), m] for t, m in self.mode_changes(u.id)]
                             for u in sc.uavs},
            "aircraft_start_s": {str(u.id): None if self.aircraft.boot_unix_s(u.id) is None
                                 else round(self.to_mission_time(
                                     self.aircraft.boot_unix_s(u.id)), 3) for u in sc.uavs},
            "events": self.events,
        }
        if self.airspace_monitor is not None:
            from sitl_sim.harness.fast_mission import airspace_summary

            self.airspace_monitor.finish()
            extras["airspace"] = airspace_summary(
                self.airspace_monitor, sc, [self.reports(u.id).counters for u in sc.uavs])
        return extras

    # -- helpers ---------------------------------------------------------------------
    def _event(self, what: str, t_s: float | None) -> None:
        self.events.append({"what": what, "t_s": t_s,
                            "wall_s": round(time.monotonic() - self._t_start, 3)})

    def _progress(self, total_s: float, final: bool = False) -> None:
        if not self.config.progress:
            return
        now = time.monotonic()
        tty = sys.stderr.isatty()
        if now < self._next_progress and not final:
            return
        self._next_progress = now + (_PROGRESS_EVERY_S if tty else _PROGRESS_EVERY_S_NO_TTY)
        for uid, follower in self._tlog_followers.items():
            self._live_commands[uid] = self._live_commands.get(uid, 0) + sum(
                1 for r in follower.poll() if r.msg_id == SET_ATTITUDE_TARGET_ID)
        m = self.recorder.means() if self.recorder.records else {}
        elapsed = max(self.t_s, 0.0) if self.recorder.records else 0.0
        mgmc = (f"mGMC {m['mean_mgmc_with_uavs']:.4g} with UAVs vs "
                f"{m['mean_mgmc_ground_only']:.4g} without" if m else "waiting for truth")
        cmds = "/".join(str(self._live_commands.get(u.id, 0)) for u in self.scenario.uavs)
        line = f"relay-sim run: {elapsed:5.1f} / {total_s:g} s | mean {mgmc} | commands {cmds}"
        if tty:
            print("\r" + line + ("\n" if final else ""), end="", file=sys.stderr, flush=True)
        else:
            print(line, file=sys.stderr, flush=True)

    def _install_signal_handlers(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return

        def handle(signum, frame):  # noqa: ARG001 - the signal API's signature
            if self.should_exit:
                self.force_exit = True
                raise KeyboardInterrupt
            log.warning("%s: stopping the mission", signal.Signals(signum).name)
            self.should_exit = True

        signal.signal(signal.SIGINT, handle)
        signal.signal(signal.SIGTERM, handle)


def run_mission(config: RunConfig,
                on_period: Callable[[LiveMission, PeriodRecord], None] | None = None
                ) -> MissionResult:
    """Run one real-time mission to the end and return its result (outputs written)."""
    return LiveMission(config, on_period).run()
