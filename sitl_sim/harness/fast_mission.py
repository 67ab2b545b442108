"""A whole mission in fast time: `run_fast` flies a `sitl_sim.harness.fast_time.FastWorld`
and returns its `sitl_sim.harness.mission.MissionResult`, the result type of
`relay-sim run` too; it writes nothing.

`apply_overrides` gives the experiment knobs (metric, horizon preset, fleet, number of
UAVs); `replay_aircraft_starts` turns a real-time run's summary into the autopilot boots
that reproduce its delays from boot to first command; `airspace_summary` is
summary.json's ``"airspace"`` in both modes.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

from protocol.errors import ProtocolError
from protocol.params import HORIZON_PRESETS_S, METRICS
from protocol.scenario import Scenario
from sitl_sim.harness.fast_time import FastWorld

__all__ = ["apply_overrides", "replay_aircraft_starts", "airspace_summary", "run_fast"]

log = logging.getLogger(__name__)


def apply_overrides(
    scenario: Scenario,
    *,
    metric: str | None = None,
    horizon_s: int | None = None,
    speed_m_s: float | None = None,
    max_turn_rate_rad_s: float | None = None,
    n_uavs: int | None = None,
) -> Scenario:
    """``scenario`` with experiment overrides (None keeps the scenario's value).

    ``horizon_s`` picks a Table 3 row (5, 10, 15, 20, 25); ``n_uavs`` keeps the first N
    UAVs of the scenario.
    """
    planner, fleet, uavs = scenario.planner, scenario.fleet, scenario.uavs
    if metric is not None:
        if metric not in METRICS:
            raise ProtocolError("--metric", f"must be one of {list(METRICS)}, got {metric!r}")
        planner = dataclasses.replace(planner, metric=metric)
    if horizon_s is not None:
        if horizon_s not in HORIZON_PRESETS_S:
            raise ProtocolError("--horizon", f"must be one of {sorted(HORIZON_PRESETS_S)} "
                                             f"(Table 3), got {horizon_s!r}")
        planner = dataclasses.replace(planner, horizon_steps_s=HORIZON_PRESETS_S[horizon_s])
    changes = {}
    if speed_m_s is not None:
        changes["speed_m_s"] = speed_m_s
    if max_turn_rate_rad_s is not None:
        changes["max_turn_rate_rad_s"] = max_turn_rate_rad_s
    if changes:
        try:
            fleet = dataclasses.replace(fleet, **changes)
        except ProtocolError as exc:
            flag = {"speed_m_s": "--speed", "max_turn_rate_rad_s": "--max-turn-rate"}.get(
                exc.path, exc.path)
            raise ProtocolError(flag, exc.message) from None
    if n_uavs is not None:
        if not 1 <= n_uavs <= len(uavs):
            raise ProtocolError("--uavs", f"must be in 1..{len(uavs)} (the scenario's UAVs), "
                                          f"got {n_uavs!r}")
        uavs = uavs[:n_uavs]
    return dataclasses.replace(scenario, planner=planner, fleet=fleet, uavs=uavs)


def replay_aircraft_starts(run_summary: dict) -> dict[int, float]:
    """Per-UAV ``aircraft_start_s`` that replays a real-time run's start in fast time.

    In the run, UAV i's autopilot booted at A_i and its first command came delta_i
    later, at its companion's first tick after the boot. In fast time the companions
    tick on the grid k T_s, so a boot at A'_i = m T_s - (delta_i mod T_s) gives the same
    delay to the first tick after the boot; m T_s is the grid point nearest A_i +
    delta_i, so the boot moves by at most T_s / 2 against the traffic (one period later
    if that would be before mission time 0).
    """
    period = float(run_summary["control_period_s"])
    starts = run_summary["aircraft_start_s"]
    out = {}
    for u in run_summary["uavs"]:
        a = starts.get(str(u["id"]))
        first = u.get("first_command_s")
        if a is None or first is None:
            out[u["id"]] = max(0.0, float(a or 0.0))
            continue
        delta = max(0.0, first - a) % period
        start = round((a + delta) / period) * period - delta
        out[u["id"]] = start + period if start < 0.0 else start
    return out


def airspace_summary(monitor, scenario: Scenario, counters: list[dict]) -> dict:
    """summary.json's ``"airspace"``: the monitor's figures and the companions' conflicts."""
    out = monitor.summary()
    out["constrained"] = scenario.airspace is not None
    out["plan_conflicts"] = sum(c.get("plan_conflicts", 0) for c in counters)
    out["plans_substituted"] = sum(c.get("plans_substituted", 0) for c in counters)
    return out


def run_fast(
    scenario: Scenario,
    duration_s: float,
    seed: int = 0,
    planner: str = "ga",
    *,
    metric: str | None = None,
    horizon_s: int | None = None,
    speed_m_s: float | None = None,
    max_turn_rate_rad_s: float | None = None,
    n_uavs: int | None = None,
    aircraft_start_s: float | Mapping[int, float] = 0.0,
    city=None,
    obstruction=None,
    on_period: Callable | None = None,
    progress: bool = False,
    autopilot: str = "ardupilot",
    record_dir: Path | None = None,
    plan_threads: int = 1,
    plan_processes: int = 0,
):
    """A whole mission in fast time; returns its `MissionResult` (writes nothing).

    ``on_period(world, record)`` is called after every period. ``city`` / ``obstruction``
    may be passed in to share them between runs of one scenario. ``aircraft_start_s``
    (one value, or one per UAV id) boots the autopilots that long after the traffic
    starts, holding the UAVs at their start positions until then: a real-time run
    starts them once relay-ground publishes, and `replay_aircraft_starts` of its
    summary replays that start. ``autopilot`` picks the stand-in's profile and the
    companions' autopilot type ("ardupilot" or "px4"). ``record_dir``: each companion
    keeps a flight record there (``companion-<N>.mcap``, for `relay-sim replay`).
    ``plan_threads`` > 1 solves each period's plans on that many threads, and
    ``plan_processes`` > 0 in that many worker processes, with the same records
    (`sitl_sim.harness.plan_pool`).
    """
    from sitl_sim.harness.mission import AUTOPILOT_CHOICES, PLANNER_CHOICES, MissionResult

    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ProtocolError("--duration", f"must be a finite number > 0, got {duration_s!r}")
    if planner not in PLANNER_CHOICES:
        raise ProtocolError("--planner", f"must be one of {list(PLANNER_CHOICES)}, got "
                                         f"{planner!r}")
    if autopilot not in AUTOPILOT_CHOICES:
        raise ProtocolError("--autopilot", f"must be one of {list(AUTOPILOT_CHOICES)}, got "
                                           f"{autopilot!r}")
    sc = apply_overrides(scenario, metric=metric, horizon_s=horizon_s, speed_m_s=speed_m_s,
                         max_turn_rate_rad_s=max_turn_rate_rad_s, n_uavs=n_uavs)
    wall0 = time.perf_counter()
    world = FastWorld(sc, seed=seed, planner=planner, city=city, obstruction=obstruction,
                      aircraft_start_s=aircraft_start_s, autopilot=autopilot,
                      record_dir=record_dir, plan_threads=plan_threads,
                      plan_processes=plan_processes)
    n_periods = max(1, int(math.floor(duration_s / world.period_s + 1e-9)))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_periods, desc="relay-sim fast", unit="period", leave=False)
    try:
        for _ in range(n_periods):
            rec = world.step()
            if on_period is not None:
                on_period(world, rec)
            if bar is not None:
                bar.update(1)
    except BaseException:
        if world.plan_runner is not None:  # its threads or processes end with the mission
            world.plan_runner.shutdown()
        raise
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - wall0
    world.finish()
    world.airspace_monitor.finish()
    extras = {
        "wall_time_s": wall,
        "final_modes": {str(u.id): u.autopilot.mode.name for u in world.uavs},
        "aircraft_start_s": {str(u.id): u.start_s for u in world.uavs},
        "airspace": airspace_summary(world.airspace_monitor, sc,
                                     [u.reports.counters for u in world.uavs]),
        "autopilot": autopilot,
        "fence": {str(u.id): u.core.setup.fence_state for u in world.uavs},
    }
    log.info("fast mission: %d periods in %.2f s of wall time", n_periods, wall)
    return MissionResult(
        mode="fast", scenario=sc, duration_s=float(duration_s), seed=int(seed), planner=planner,
        records=world.records,
        command_arrivals_s={u.id: np.asarray(u.arrivals_s) for u in world.uavs},
        final_network=world.recorder.last_network, extras=extras,
        command_period_s=world.command_period_s,
        diagnostics={u.id: u.reports.diagnostics(world.epoch_s) for u in world.uavs})
