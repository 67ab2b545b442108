"""The relay-companion service: the I/O shell and the steady control clock around the core.

Theory of operation (the uvicorn shape). `CompanionService(config).run()` is
``startup()``, then ``main_loop()``, then ``shutdown()``:

* startup loads the scenario, opens the MAVLink link (a ``udpin:`` port already bound
  on this host is an error, exit 2) and the bus, and asks the bus whether this UAV's
  liveliness token is already alive: another companion then commands this UAV, and
  this one refuses (`IdentityConflict`, exit 2) unless started with ``takeover``. It
  subscribes to the ground fixes, the peers' plans and the peers' liveliness (with
  history, so peers already alive are seen) and declares its token at once (a rival
  starting later sees it; a peer seeing it knows its plans are heard). Then it loads
  the city, builds the obstruction model, the planner and the `CompanionCore`, runs
  one throw-away plan so the numba kernels are compiled or loaded before the first
  tick (never inside the timed loop), and finally freezes the garbage collector's view
  of everything loaded (``gc.freeze``: a full collection over the libraries' objects
  took 0.2-0.6 s, enough to miss a tick). Bus callbacks only put the sample in the
  `Inbox` (bounded per key and in bytes; surplus is shed there, per key, before any
  decoding) and return; what arrives while loading waits there.
* main_loop runs on ``time.monotonic``. Ticks lie on the grid t_k = t_0 + k T with
  absolute deadlines, so the period never drifts. Each pass: hand inbox samples to the
  core within the input budget (at most ``input_budget_fraction`` T of work and
  ``input_max_per_period`` samples per period, and never past the next tick; the rest
  waits, and its oldest samples are shed by newer ones), drain the MAVLink link into
  the core, send our 1 Hz heartbeat and then what ``core.poll`` asks for, collect a
  finished plan (``cycle.collect``: publish it), and when t_k comes, run the tick of the
  `companion.core.ControlCycle`: the tick's ONE command first, then the UavState, then
  the plan for t_{k+1} submitted to the planner thread (`ThreadRunner`) with a deadline
  of ``planning_fraction`` T after t_k. The thread only computes
  (`companion.core.solve` on a frozen `PlanRequest`); the main thread keeps
  receiving and is never blocked by it, so a slow plan cannot delay a command: the
  core falls back on the previous plan for at most ``fallback_horizon_s`` and then
  withholds commands (a hung planner leaves the aircraft to the autopilot's GUIDED
  timeout while the heartbeats go on). Between events the loop sleeps in ``select``
  on the link (at most 50 ms, so signals are noticed quickly).
  A tick reached more than ``late_tick_fraction`` T late (the process was stalled) is
  skipped, and so is every grid tick already past: the loop moves to the next tick on
  the grid and counts the missed ones.
  Every ``diag_every_ticks`` ticks, once the plan is on its way, the tick ends by
  publishing a `CompanionReport` (``core.report``: the counters, the peers of the plan
  just prepared, the link state) on the diag key: a few dozen counters copied into a
  dict and one small JSON payload, after the command and never before it.
* shutdown (SIGINT or SIGTERM; handlers only set flags) waits for a running plan (at
  most ``_PLAN_WAIT_S``: the worker is a daemon thread, so a hung planner cannot hold
  the process), publishes a last report and logs the same counters, closes the bus (the
  token is withdrawn, peers see the delete) and the link. A second signal skips the
  wait. Exit code 0; 130 after a forced exit.

Flight record (``--record``): the core is then a `companion.core.RecordingCore`, which
hands every input to the `companion.daemon.flight_recorder.FlightRecorder` as it takes
it; the service adds every frame it sends and every payload it publishes. The recorder
only appends to a bounded queue on this thread; its own thread writes the file.

Fault injection (a test hook, never for flight): `companion.daemon.fault.FaultInjection`
makes the planner hang on purpose; relay-companion's hidden ``--fault`` flag sets it.

Logging: every repeated warning or error is rate-limited (`protocol.links.logs`); an
unexpected exception logs its traceback once per site, then one line per interval.

Time base: the core works in UNIX seconds (fix stamps and plans are UNIX times), taken
as monotonic + an offset read once at startup, so the control clock stays steady even
if the system clock is stepped; keep the clock NTP-disciplined before starting.
"""

from __future__ import annotations

import gc
import logging
import math
import queue
import signal
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass

import numpy as np

from companion.control.planners import make_planner
from companion.core import (
    CompanionCore,
    ControlCycle,
    InlineRunner,
    LinkState,
    RecordingCore,
    TickCommand,
    solve,
    warm_up_request,
)
from companion.daemon.autopilot_link import AutopilotLink
from companion.daemon.config import ConfigError, DaemonConfig
from companion.daemon.fault import FaultInjection
from companion.daemon.inbox import Inbox
from companion.daemon.notify import Notifier
from companion.tracking import kalman
from protocol import keys
from protocol import recording as rec
from protocol.errors import ProtocolError
from protocol.links.bus import Bus, ZenohBus
from protocol.links.logs import LogLimiter
from protocol.links.zenoh_config import zenoh_config
from protocol.messages import encode

__all__ = ["CompanionService", "ThreadRunner", "InlineRunner", "ServiceCounters",
           "FaultInjection", "IdentityConflict"]

log = logging.getLogger(__name__)

_MAX_WAIT_S = 0.05  # longest sleep, so a signal is noticed within 50 ms
_WAITING_LOG_S = 5.0
_PLAN_WAIT_S = 1.0  # at shutdown, the longest wait for a running plan
_INPUT_MARGIN_S = 0.005  # input work stops this long before the next tick is due
_IDENTITY_TIMEOUT_S = 2.0  # longest wait for the answer to "is this UAV alive?"
# A plan running this many control periods is stuck: the systemd watchdog pings stop.
_STUCK_PLAN_PERIODS = 4


class IdentityConflict(ProtocolError):
    """This UAV's liveliness token is already alive in the fleet: another companion."""


class ThreadRunner:
    """Plans in one daemon worker thread (the main thread keeps the clock).

    The thread is a daemon so that a planner that never returns cannot keep the process
    alive: `shutdown` waits at most ``wait_s`` for the running plan, then leaves it.
    """

    def __init__(self, wait_s: float = _PLAN_WAIT_S) -> None:
        self.wait_s = wait_s
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._work, name="planner", daemon=True)
        self._thread.start()

    def _work(self) -> None:
        while True:
            item = self._jobs.get()
            if item is None:
                return
            future, fn = item
            if not future.set_running_or_notify_cancel():
                continue
            try:
                future.set_result(fn())
            except BaseException as exc:  # handed to the core like any planner error
                future.set_exception(exc)

    def submit(self, fn: Callable[[], object]) -> Future:
        future: Future = Future()
        self._jobs.put((future, fn))
        return future

    def shutdown(self, wait: bool) -> None:
        self._jobs.put(None)
        if wait:
            self._thread.join(self.wait_s)
            if self._thread.is_alive():
                log.warning("the planner is still running after %.1f s: left behind",
                            self.wait_s)


@dataclass
class ServiceCounters:
    handler_errors: int = 0  # unexpected errors while handling one input
    publish_errors: int = 0
    input_deferred: int = 0  # passes that left samples waiting: the input budget ran out


def _known_keys(scenario, fleet: str) -> set[str]:
    """The input keys of the scenario's vehicles and UAVs: the inbox's known class."""
    known = {keys.ground_gps(fleet, g.id) for g in scenario.ground}
    for u in scenario.uavs:
        known |= {keys.uav_plan(fleet, u.id), keys.uav_state(fleet, u.id),
                  keys.alive_uav(fleet, u.id)}
    return known


def _default_link(config: DaemonConfig) -> AutopilotLink:
    return AutopilotLink.open(config.mavlink_url, source_system=config.uav_id,
                              source_component=config.policy.source_component,
                              heartbeat_period_s=config.policy.heartbeat_period_s,
                              autopilot_component=config.policy.target_component,
                              signing_key=config.signing_key,
                              pin_timeout_s=config.policy.heartbeat_timeout_s,
                              warn_interval_s=config.policy.invalid_log_interval_s)


def _default_bus(config: DaemonConfig) -> Bus:
    return ZenohBus(zenoh_config(config.zenoh_config, config.zenoh_connect,
                                 config.zenoh_listen))


class CompanionService:
    """One relay-companion process: `run()` = startup, main_loop, shutdown."""

    def __init__(
        self,
        config: DaemonConfig,
        *,
        bus_factory: Callable[[DaemonConfig], Bus] = _default_bus,
        link_factory: Callable[[DaemonConfig], object] = _default_link,
        runner: ThreadRunner | InlineRunner | None = None,
        clock: Callable[[], float] = time.monotonic,
        unix_clock: Callable[[], float] = time.time,
        fault: FaultInjection | None = None,
        takeover: bool = False,
        notifier: Notifier | None = None,
    ) -> None:
        self.config = config
        self.fault = fault
        self.notifier = notifier if notifier is not None else Notifier()
        self.takeover = bool(takeover)
        self._bus_factory = bus_factory
        self._link_factory = link_factory
        self._runner = runner
        self._clock = clock
        self._unix_clock = unix_clock
        self.should_exit = False
        self.force_exit = False
        self.counters = ServiceCounters()
        self.core: CompanionCore | None = None
        self.bus: Bus | None = None
        self.link = None
        self.recorder = None  # the flight record (--record), companion.daemon.flight_recorder
        self._token = None
        self._inbox = Inbox(clock=clock)
        self._log = LogLimiter(log, config.policy.invalid_log_interval_s, clock=clock)
        self._input_spent_s = 0.0  # input work in the current control period
        self._input_left = config.input_max_per_period  # samples left in this period
        self._unix_offset_s = 0.0
        self.cycle: ControlCycle | None = None  # the tick sequence (companion.core)
        self._tick_index = 0
        self._loop_t0 = 0.0
        self._started = False

    # -- lifecycle ------------------------------------------------------------------
    def run(self) -> int:
        if threading.current_thread() is threading.main_thread():
            self.install_signal_handlers()
        try:
            self.startup()
            self.main_loop()
        finally:
            self.shutdown()
        return 130 if self.force_exit else 0

    def install_signal_handlers(self) -> None:
        def handle(signum, frame):  # noqa: ARG001 - the signal API's signature
            if self.should_exit:
                self.force_exit = True
            self.should_exit = True

        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, handle)

    def unix(self, mono_s: float) -> float:
        return mono_s + self._unix_offset_s

    def startup(self) -> None:
        from companion.comms.obstruction import Obstruction
        from protocol.buildings import load_city
        from protocol.scenario import load_scenario

        cfg = self.config
        self._unix_offset_s = self._unix_clock() - self._clock()
        t0 = time.perf_counter()
        scenario = load_scenario(cfg.scenario)
        try:
            scenario.uav(cfg.uav_id)
        except ProtocolError as exc:
            raise ConfigError("--uav-id", f"{exc.message} in {scenario.source}") from None
        # The link and the identity first: a port in use or a UAV already commanded by
        # another companion is an error before seconds of loading.
        self.link = self._link_factory(cfg)
        self.bus = self._bus_factory(cfg)
        token_key = keys.alive_uav(cfg.policy.fleet, cfg.uav_id)
        self._refuse_if_alive(token_key)
        # Subscribe, then declare the token at once, so that a companion started after
        # this one sees it, and a peer that sees it knows we hear its plans. What arrives
        # while the rest loads waits in the inbox (bounded as ever).
        self._inbox = Inbox(_known_keys(scenario, cfg.policy.fleet), clock=self._clock)
        put = self._inbox.put
        self.bus.subscribe(keys.ground_gps_all(cfg.policy.fleet), lambda k, p: put("fix", k, p))
        self.bus.subscribe(keys.uav_plan_all(cfg.policy.fleet), lambda k, p: put("plan", k, p))
        self.bus.subscribe(keys.uav_state_all(cfg.policy.fleet), lambda k, p: put("state", k, p))
        self.bus.subscribe_liveliness(keys.alive_uav_all(cfg.policy.fleet),
                                      lambda k, a: put("alive", k, a), history=True)
        self._token = self.bus.declare_token(token_key)
        city = load_city(scenario)
        obstruction = Obstruction(city) if city.n_buildings else None
        planner = make_planner(cfg.policy.planner)
        start_s = self.unix(self._clock())
        core_args = dict(rng=np.random.default_rng(cfg.policy.rng_seed),
                         obstruction=obstruction, planner=planner, start_s=start_s)
        if cfg.record is None:
            self.core = CompanionCore(scenario, cfg.policy, **core_args)
        else:  # every input of the core, and what it sends and publishes, to the record
            self.recorder = self._open_record(scenario, start_s)
            self.core = RecordingCore(scenario, cfg.policy, sink=self.recorder.put,
                                      **core_args)
        t1 = time.perf_counter()
        # Compile or load the numba kernels now, with a throw-away generator. The kernels
        # run before the planner first looks at its budget, so one control period bounds
        # the warm-up without skipping any of them (an anytime planner would run on).
        solve(warm_up_request(scenario, cfg.uav_id, planner, obstruction),
              np.random.default_rng(0), budget_s=self.core.period_s, clock=time.perf_counter)
        kalman.warm_up()  # the tracker's kernels too, before the first fix
        log.info("scenario %s: %d buildings, %d ground vehicles, UAV %d, planner %s, "
                 "period %.3g s; loaded in %.2f s, planner warmed up in %.2f s",
                 scenario.source, city.n_buildings, len(scenario.ground), cfg.uav_id,
                 cfg.policy.planner, self.core.period_s, t1 - t0, time.perf_counter() - t1)
        if self._runner is None:
            self._runner = ThreadRunner()
        core = self.core
        self.cycle = ControlCycle(
            core, self._runner, send=self._send, publish=self._publish,
            report=self._publish_report, now=lambda: self.unix(self._clock()),
            planner_clock=self._clock,
            wrap_job=None if self.fault is None else
            (lambda job: self.fault.wrap(job, self._clock, self._loop_t0)),
            on_prepare_error=self._prepare_failed)
        # Everything loaded so far (numpy, scipy, numba, zenoh, the dialect, the city)
        # lives as long as the process: move it out of the collector's reach. A full
        # collection over it took 0.2-0.6 s, long enough to miss a tick; from now on it
        # only walks what the loop itself allocates.
        gc.collect()
        gc.freeze()
        self._started = True
        self.notifier.ready(f"UAV {cfg.uav_id} ready: fleet {cfg.policy.fleet}, "
                            f"MAVLink {cfg.mavlink_url}")
        if self.notifier.watchdog_enabled:
            log.info("systemd watchdog: WATCHDOG=1 every %.1f s from ticks on time while "
                     "the planner is not stuck", self.notifier.watchdog_interval_s)
        log.info("relay-companion UAV %d ready: fleet %r, MAVLink %s, command style %s, "
                 "token %s; input held at most %.0f MiB", cfg.uav_id, cfg.policy.fleet,
                 cfg.mavlink_url, f"{cfg.policy.autopilot} {cfg.policy.style}", core.token_key,
                 self._inbox.bound_bytes / 2**20)

    def _refuse_if_alive(self, token_key: str) -> None:
        """`IdentityConflict` if this UAV's token is alive (unless ``takeover``)."""
        cfg = self.config
        alive = self.bus.alive(token_key, _IDENTITY_TIMEOUT_S)
        if alive and not self.takeover:
            log.error("UAV %d is already alive in fleet %r (token %s): another companion "
                      "commands it; refusing to start", cfg.uav_id, cfg.policy.fleet, token_key)
            raise IdentityConflict("--uav-id", f"UAV {cfg.uav_id} is already alive in fleet "
                                   f"{cfg.policy.fleet!r} (token {token_key}): another companion "
                                   "commands it; stop that one first, or give --takeover for "
                                   "a deliberate restart")
        if alive:
            log.warning("--takeover: UAV %d's token is alive (another companion?); taking "
                        "over", cfg.uav_id)

    def main_loop(self) -> None:
        core = self.core
        assert core is not None and self.link is not None
        period = core.period_s
        late_tol = self.config.late_tick_fraction * period
        t0 = self._clock()
        self._loop_t0 = t0
        self._tick_index = 0
        if self.fault is not None:
            log.warning("TEST HOOK ACTIVE: %s", self.fault)
        next_tick = t0
        next_counters = t0 + self.config.counters_period_s
        next_waiting_log = t0
        while not self.should_exit:
            now = self._clock()
            self._drain_bus(next_tick)
            self._drain_link()
            self.link.heartbeat(now)  # before any request: the autopilot hears us first
            self._send_all(core.poll(self.unix(now)))
            self.cycle.collect()
            if core.link_state is LinkState.WAITING and now >= next_waiting_log:
                log.info("waiting for the autopilot's heartbeat on %s", self.config.mavlink_url)
                next_waiting_log = now + _WAITING_LOG_S
            now = self._clock()
            if now >= next_tick:
                if now - next_tick > late_tol:
                    k_next = math.floor((now - t0) / period) + 1
                    missed = k_next - self._tick_index
                    core.note_missed_ticks(missed)
                    self._log.warn("missed", "%d tick(s) missed (%.0f ms late): skipping to "
                                   "the next one", missed, 1e3 * (now - next_tick))
                    self._tick_index = k_next
                    next_tick = t0 + k_next * period
                else:
                    out = self.cycle.tick(self.unix(next_tick), self._tick_index)
                    self._log_tick(out.tick)
                    self._watchdog(next_tick, period)
                    self._tick_index += 1
                    next_tick = t0 + self._tick_index * period
                self._input_spent_s = 0.0  # a new control period: a new input budget
                self._input_left = self.config.input_max_per_period
            if now >= next_counters:
                self.log_counters()
                next_counters = now + self.config.counters_period_s
            wake = min(next_tick, core.next_setpoint_s - self._unix_offset_s)  # px4 stream
            self.link.wait(min(_MAX_WAIT_S, max(0.0, wake - self._clock())))

    def _watchdog(self, tick_mono: float, period: float) -> None:
        """WATCHDOG=1 (at systemd's cadence) from a tick that ran on time, unless the
        plan in the worker thread has run for ``_STUCK_PLAN_PERIODS`` periods: a stuck
        planner, or a stalled loop, stops the pings and systemd restarts the process."""
        age_s = self.cycle.plan_age_s(self.unix(tick_mono))
        if age_s is None or age_s <= _STUCK_PLAN_PERIODS * period:
            self.notifier.watchdog(tick_mono)

    def _prepare_failed(self, tick: int) -> None:
        self.counters.handler_errors += 1
        self._log.exception("prepare", "preparing the plan for tick %d failed", tick)

    def _log_tick(self, cmd: TickCommand) -> None:
        k = self._tick_index
        state = cmd.link_state.value
        if cmd.command_rad_s is None:
            if cmd.source == "withheld":
                log.info("tick %d: no command: no fresh plan (link %s)", k, state)
                return
            # While waiting for the first heartbeat the waiting line says it all.
            level = logging.DEBUG if cmd.link_state is LinkState.WAITING else logging.INFO
            log.log(level, "tick %d: no command (autopilot link %s)", k, state)
            return
        f = cmd.plan.fields if cmd.plan is not None else {}
        cost, beta, dt = f.get("cost"), f.get("beta"), f.get("plan_time_s")
        log.info("tick %d: u=%+.2f rad/s (%s), J=%s beta=%s, plan %s (%s, %s evaluations), "
                 "tracks %s, peers %s, link %s", k, cmd.command_rad_s, cmd.source,
                 "-" if cost is None else f"{cost:.4g}", "-" if beta is None else beta,
                 "-" if dt is None else f"{1e3 * dt:.0f} ms", f.get("stop_reason", "-"),
                 f.get("evaluations", "-"), f.get("tracks", "-"), f.get("peers", "-"), state)

    def _drain_bus(self, next_tick: float) -> None:
        """Hand inbox samples to the core within the period's input budget (time and
        count), stopping ``_INPUT_MARGIN_S`` before the next tick is due."""
        core, clock = self.core, self._clock
        start = clock()
        stop = min(start + self.config.input_budget_fraction * core.period_s
                   - self._input_spent_s, next_tick - _INPUT_MARGIN_S)
        left = self._input_left
        while left > 0 and clock() < stop:
            item = self._inbox.pop()
            if item is None:
                break
            left -= 1
            kind, key, value, recv_mono = item
            now_s = self.unix(recv_mono)
            try:
                if kind == "fix":
                    core.on_fix(key, value, now_s)
                elif kind == "plan":
                    core.on_peer_plan(key, value, now_s)
                elif kind == "state":
                    core.on_peer_state(key, value, now_s)
                else:
                    core.on_peer_liveliness(key, bool(value), now_s)
            except Exception:  # one bad input must never stop the loop
                self.counters.handler_errors += 1
                self._log.exception(f"handle-{kind}", "error while handling a %s sample on "
                                    "%.100s", kind, key)
        self._input_left = left
        self._input_spent_s += clock() - start
        if len(self._inbox):
            self.counters.input_deferred += 1

    def _drain_link(self) -> None:
        now_s = self.unix(self._clock())
        for msg in self.link.receive():
            try:
                self.core.on_telemetry(msg, now_s)
            except Exception:
                self.counters.handler_errors += 1
                self._log.exception("telemetry", "error while handling %s", msg.get_type())

    def _open_record(self, scenario, start_s: float):
        from companion.daemon.flight_recorder import FlightRecorder, meta_fields, record_path

        cfg = self.config
        path = record_path(cfg.record, cfg.uav_id)
        notes = {} if self.fault is None else {"fault": str(self.fault)}
        recorder = FlightRecorder(path, meta_fields(cfg, scenario, start_s, notes),
                                  max_bytes=int(cfg.record_max_mb * 2**20))
        log.info("flight record: %s (at most %.0f MiB)", path, cfg.record_max_mb)
        return recorder

    def _send(self, msg) -> None:
        ok = self.link.send(msg)
        if self.recorder is not None:  # the frame as the link packed it
            buf = msg.get_msgbuf()
            self.recorder.put(rec.MAVLINK_OUT, self.unix(self._clock()), {
                "msg": msg.get_type(), "frame": None if buf is None else bytes(buf),
                "ok": bool(ok)})

    def _send_all(self, messages) -> None:
        for msg in messages:
            self._send(msg)

    def _publish(self, key: str, payload: bytes) -> None:
        ok = True
        try:
            self.bus.publish(key, payload)
        except Exception as exc:  # a transport error must not stop the control loop
            ok = False
            self.counters.publish_errors += 1
            self._log.warn("publish", "publish on %s failed: %s", key, exc)
        if self.recorder is not None:
            self.recorder.put(rec.ZENOH_OUT, self.unix(self._clock()),
                              {"key": key, "payload": payload, "ok": ok})

    def counter_values(self) -> dict[str, int]:
        """The core's counters, this shell's, the inbox's shed samples, the inbox peak (a
        gauge: the most it has held), the MAVLink link's, then the track gauges
        (`CompanionCore.counter_values`)."""
        extra = dict(self.counters.__dict__)
        # Ticks that came while the previous plan was still running.
        extra["plans_overrun"] = self.cycle.overruns if self.cycle is not None else 0
        extra["notify_errors"] = self.notifier.errors
        extra.update(self._inbox.shed())
        extra["inbox_peak_kib"] = self._inbox.peak_bytes // 1024
        link = getattr(self.link, "counters", None)
        if link is not None:
            extra.update({f"mavlink_{k}": v for k, v in link.__dict__.items()})
        if self.recorder is not None:
            extra.update(self.recorder.counters)  # record_dropped, record_capped
        return self.core.counter_values(extra)

    def _publish_report(self, tick: int, values: dict[str, int] | None = None, *,
                        final: bool = False) -> None:
        """One CompanionReport of tick ``tick`` (counters: ``values``, default now)."""
        try:
            payload = encode(self.core.report(
                self.unix(self._clock()), tick,
                self.counter_values() if values is None else values, final=final))
        except Exception:  # beyond the message's bounds, or a bug: never stop the loop
            self.counters.publish_errors += 1
            self._log.exception("diag", "the diagnostics of tick %d were not published", tick)
            return
        self._publish(self.core.diag_key, payload)

    def log_counters(self, values: dict[str, int] | None = None) -> None:
        if self.core is None:
            return
        if values is None:
            values = self.counter_values()
        text = ", ".join(f"{k} {v}" for k, v in values.items() if v)
        log.info("counters: %s", text or "all zero")

    def shutdown(self) -> None:
        self.notifier.stopping()
        if self._runner is not None:
            self._runner.shutdown(wait=not self.force_exit)
        if self._started:
            # The last report and the last counters line: the same values.
            values = self.counter_values()
            if self.bus is not None:
                self._publish_report(max(0, self._tick_index - 1), values, final=True)
            self.log_counters(values)
        if self._token is not None:
            try:
                self._token.undeclare()
            except Exception as exc:
                log.debug("token undeclare: %s", exc)
            self._token = None
        if self.bus is not None:
            try:
                self.bus.close()
            except Exception as exc:
                log.warning("closing the bus: %s", exc)
            self.bus = None
        if self.link is not None:
            self.link.close()
            self.link = None
        if self.recorder is not None:  # last: the final report is in the record
            self.recorder.close()
            self.recorder = None
        self.notifier.close()
        if self._started:
            log.info("relay-companion UAV %d stopped", self.config.uav_id)
