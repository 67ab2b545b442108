"""Dynamic missions for the experiments: one spec in, the true metric series out.

Theory of operation. A `MissionSpec` fixes one fast-time mission completely: the
scenario seed (the city, its traffic and the planners' streams all come from it), the
duration, the fleet and planner settings, and the faults to inject. `scenario_for`
builds its scenario with the seeded generator (`sitl_sim.citygen`: 12 ground vehicles
and 30 box buildings in a 1 km street grid, ``n_uavs`` UAVs starting on the city's edge,
Sec. 5.2), and `fly_mission` flies it in `sitl_sim.harness.fast_time.FastWorld`, the
in-memory wiring of the real traffic, autopilots and companion cores.

Every control period the world's recorder scores the TRUE network (true ground
positions, true UAV positions): J_mGMC (Eq. 16, beta from that period's own network,
PAPER-NOTES), J_GMC (Eq. 9), J_WCC (Eq. 11) and the weak links (tree edges above W_d,
Fig. 17), with the UAVs and for the ground nodes alone. `MissionOutcome` keeps those
series; "the averaged sum of beta connections" of Figs. 12-16 is the mean of the
J_mGMC series over the mission.

Fault injection (beyond-robustness), all seeded from the spec:

- ``loss_prob``: every GPS fix and every peer plan is dropped on its way to each
  receiving companion with this probability, independently per receiver (a lossy
  Zenoh link); the sender is not told;
- ``gps_outlier_prob``: fixes displaced by ``TrafficParams.gps_outlier_m`` (100 m) in a
  random direction (the traffic model's outlier process);
- ``wind_enu_m_s``: a steady wind in the autopilots' aircraft model; the companions
  estimate it from their telemetry (`companion.control.wind`) and plan its drift;
- ``uav_lost_at_s``: the first UAV is lost at that time: it stops flying, relaying and
  publishing plans; the others drop it when its plans time out (``peer_timeout_s``),
  and from then on the true network has one UAV fewer.

Scenes and airspace (beyond-airspace). ``scene`` picks the city: ``grid`` (the default
above), ``crowded`` (``n_uavs`` UAVs in one layer, started circling the centre),
``head-on`` (two UAVs 600 m apart flying at each other along one east-west street) or
``delft`` (the shipped Delft district; the seed varies its traffic and the planners).
With ``airspace`` the planners get the scene's airspace (the scenario command's
defaults: keep-in 250 m beyond the city, one no-fly zone, 50 m / 15 m separation);
without, they fly the paper's unconstrained problem, and the same airspace is only
scored. Either way the true positions are scored against it at 10 Hz
(`sitl_sim.harness.airspace_monitor`), into ``MissionOutcome.airspace``.

Timing. Each companion step (tick, prediction, problem build and plan: one NMPC
iteration) is timed on the wall clock, so the search experiments can say which
planners fit in the 0.5 s control period. The planners themselves run without a
budget (fast time), so a mission is a pure function of its spec.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from protocol.params import HORIZON_PRESETS_S

__all__ = [
    "DEFAULT_HORIZON_S",
    "SCENES",
    "MissionSpec",
    "MissionOutcome",
    "generated_city",
    "scenario_for",
    "scored_airspace",
    "fly_mission",
    "uniform_horizon_s",
]

log = logging.getLogger(__name__)

DEFAULT_HORIZON_S = HORIZON_PRESETS_S[20]  # Table 3, the paper's best (PAPER-NOTES)
_PLANNERS = ("ga", "exhaustive", "random", "loiter", "none")
SCENES = ("grid", "crowded", "head-on", "delft")
HEAD_ON_GAP_M = 600.0  # head-on: the two UAVs' distance at the start (ours)


def uniform_horizon_s(n_steps: int, total_s: float = 20.0, first_s: float = 0.5
                      ) -> tuple[float, ...]:
    """N horizon steps: the control period first (PAPER-NOTES), then N - 1 equal steps."""
    if isinstance(n_steps, bool) or not isinstance(n_steps, int) or n_steps < 2:
        raise ValueError(f"n_steps: must be an integer >= 2, got {n_steps!r}")
    if not (math.isfinite(total_s) and total_s > first_s > 0):
        raise ValueError(f"total_s: must exceed first_s = {first_s:g}, got {total_s!r}")
    rest = (total_s - first_s) / (n_steps - 1)
    return (float(first_s),) + (float(rest),) * (n_steps - 1)


@dataclass(frozen=True)
class MissionSpec:
    """One fast-time mission; hashable, so equal specs run once per invocation."""

    seed: int
    duration_s: float
    n_uavs: int = 3  # Sec. 5.2
    planner: str = "ga"
    horizon_steps_s: tuple[float, ...] = DEFAULT_HORIZON_S
    speed_m_s: float = 20.0  # v, Table 2
    max_turn_rate_rad_s: float = 0.2  # omega_max, Table 2
    loss_prob: float = 0.0
    gps_outlier_prob: float = 0.0
    wind_enu_m_s: tuple[float, float] = (0.0, 0.0)
    uav_lost_at_s: float | None = None
    min_beta: int = 0  # PlannerParams.min_beta (ours; 0 = the paper)
    scene: str = "grid"  # one of SCENES
    airspace: bool = False  # plan with the scene's airspace (it is scored either way)

    def __post_init__(self) -> None:
        if self.scene not in SCENES:
            raise ValueError(f"scene: must be one of {list(SCENES)}, got {self.scene!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed: must be an integer >= 0, got {self.seed!r}")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"duration_s: must be a finite number > 0, got "
                             f"{self.duration_s!r}")
        if isinstance(self.n_uavs, bool) or not isinstance(self.n_uavs, int) \
                or not 1 <= self.n_uavs <= 16:
            raise ValueError(f"n_uavs: must be an integer in 1..16, got {self.n_uavs!r}")
        if self.planner not in _PLANNERS:
            raise ValueError(f"planner: must be one of {list(_PLANNERS)}, got "
                             f"{self.planner!r}")
        steps = tuple(float(s) for s in self.horizon_steps_s)
        if not steps or not all(math.isfinite(s) and s > 0 for s in steps):
            raise ValueError(f"horizon_steps_s: expected positive finite steps, got "
                             f"{self.horizon_steps_s!r}")
        object.__setattr__(self, "horizon_steps_s", steps)
        for name in ("speed_m_s", "max_turn_rate_rad_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")
        for name in ("loss_prob", "gps_outlier_prob"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value < 1.0):
                raise ValueError(f"{name}: must be a probability in [0, 1), got {value!r}")
        wind = tuple(float(w) for w in self.wind_enu_m_s)
        if len(wind) != 2 or not all(math.isfinite(w) for w in wind):
            raise ValueError(f"wind_enu_m_s: expected (east, north) m/s, got "
                             f"{self.wind_enu_m_s!r}")
        object.__setattr__(self, "wind_enu_m_s", wind)
        if self.uav_lost_at_s is not None:
            if not (math.isfinite(self.uav_lost_at_s) and 0 <= self.uav_lost_at_s
                    < self.duration_s):
                raise ValueError(f"uav_lost_at_s: must be None or in [0, duration_s), got "
                                 f"{self.uav_lost_at_s!r}")
            if self.n_uavs < 2:
                raise ValueError("uav_lost_at_s: needs at least two UAVs (one is lost)")
        if isinstance(self.min_beta, bool) or not isinstance(self.min_beta, int) \
                or self.min_beta < 0:
            raise ValueError(f"min_beta: must be an integer >= 0, got {self.min_beta!r}")


@dataclass(frozen=True, eq=False)
class MissionOutcome:
    """The true metric series of one mission (one entry per control period)."""

    spec: MissionSpec
    t_s: np.ndarray
    mgmc_with: np.ndarray  # J_mGMC, Eq. 16, with the UAVs
    mgmc_ground: np.ndarray  # ground nodes alone
    weak_with: np.ndarray  # weak links (tree edges above W_d), Fig. 17
    weak_ground: np.ndarray
    gmc_with: np.ndarray  # J_GMC, Eq. 9
    wcc_with: np.ndarray  # J_WCC, Eq. 11
    step_ms: np.ndarray  # wall time of every companion step after each UAV's first
    wall_s: float  # the whole mission's wall time
    desired_weight: float
    counters: dict[str, int] = field(default_factory=dict)
    airspace: dict = field(default_factory=dict)  # summary.json's "airspace"

    @property
    def mean_mgmc(self) -> float:
        return float(np.mean(self.mgmc_with))

    @property
    def mean_mgmc_ground(self) -> float:
        return float(np.mean(self.mgmc_ground))

    @property
    def mean_weak(self) -> float:
        return float(np.mean(self.weak_with))

    @property
    def mean_weak_ground(self) -> float:
        return float(np.mean(self.weak_ground))


@functools.lru_cache(maxsize=64)
def generated_city(seed: int, n_uavs: int, uav_start: str = "edge",
                   keep_in_margin_m: float | None = None, n_no_fly: int = 0):
    """The generated city of ``seed`` with ``n_uavs`` UAVs (cached per process)."""
    from sitl_sim.citygen import CityParams, generate_city

    return generate_city(CityParams(n_uavs=n_uavs, uav_start=uav_start,
                                    keep_in_margin_m=keep_in_margin_m, n_no_fly=n_no_fly),
                         np.random.default_rng(seed), seed=seed)


def _head_on(city):
    """Two UAVs on the east-west street nearest the centre, flying at each other; the
    no-fly zones that would lie within 150 m of their starts are left out."""
    from protocol.scenario import UavSpec

    sc, layout = city.scenario, city.layout
    w = layout.street_width_m
    ys = layout.street_offsets_m(1) + 0.5 * w
    y = float(ys[np.argmin(np.abs(ys))])
    z = sc.uavs[0].position_m[2]
    half = 0.5 * HEAD_ON_GAP_M
    uavs = (UavSpec(1, (-half, y, z), 0.0), UavSpec(2, (half, y, z), math.pi))
    air = sc.airspace
    if air is not None:
        from protocol.airspace import signed_distance_m

        starts = np.array([u.position_m[:2] for u in uavs])
        zones = tuple(r for r in air.no_fly_m if (-signed_distance_m(r, starts)).min() >= 150.0)
        air = dataclasses.replace(air, no_fly_m=zones)
    return dataclasses.replace(sc, uavs=uavs, airspace=air)


@functools.lru_cache(maxsize=4)
def _delft():
    from protocol.scenario import load_scenario
    from sitl_sim.scenarios import DELFT_SCENARIO

    return load_scenario(DELFT_SCENARIO)


def _scene(spec: MissionSpec):
    """The scene's scenario, with its airspace (planned with or not, per ``spec``)."""
    if spec.scene == "delft":
        sc = _delft()
    else:
        n = 2 if spec.scene == "head-on" else spec.n_uavs
        start = "centre" if spec.scene == "crowded" else "edge"
        city = generated_city(spec.seed, n, start, 250.0, 1)
        sc = _head_on(city) if spec.scene == "head-on" else city.scenario
    return sc


def scenario_for(spec: MissionSpec):
    """The `Scenario` of ``spec``: the scene with the spec's settings applied. Without
    ``spec.airspace`` its airspace is removed (`scored_airspace` still has it)."""
    if spec.scene == "grid" and not spec.airspace:
        sc = generated_city(spec.seed, spec.n_uavs).scenario
    else:
        sc = _scene(spec)
        if not spec.airspace:
            sc = dataclasses.replace(sc, airspace=None)
    planner = dataclasses.replace(sc.planner, horizon_steps_s=spec.horizon_steps_s,
                                  min_beta=spec.min_beta)
    fleet = dataclasses.replace(sc.fleet, speed_m_s=spec.speed_m_s,
                                max_turn_rate_rad_s=spec.max_turn_rate_rad_s)
    traffic = dataclasses.replace(sc.traffic, gps_outlier_prob=spec.gps_outlier_prob)
    sitl = dataclasses.replace(sc.sitl, wind_enu_m_s=spec.wind_enu_m_s)
    return dataclasses.replace(sc, planner=planner, fleet=fleet, traffic=traffic, sitl=sitl)


def scored_airspace(spec: MissionSpec):
    """The airspace a mission is scored against: the scene's, or separation alone."""
    from protocol.airspace import Airspace

    if spec.scene == "grid" and not spec.airspace:
        return Airspace()
    return _scene(spec).airspace or Airspace()


def fly_mission(spec: MissionSpec) -> MissionOutcome:
    """Fly ``spec`` in fast time; the module docstring says what is recorded. Message
    loss and the lost UAV are the world's `FaultPlan`."""
    from sitl_sim.harness.fast_mission import airspace_summary
    from sitl_sim.harness.fast_time import FastWorld
    from sitl_sim.harness.fault_plan import FaultPlan

    sc = scenario_for(spec)
    wall0 = time.perf_counter()
    faults = FaultPlan(loss_prob=spec.loss_prob, loss_seed=spec.seed,
                       uav_lost_at_s=spec.uav_lost_at_s)
    world = FastWorld(sc, seed=spec.seed, planner=spec.planner,
                      score_airspace=scored_airspace(spec), faults=faults)
    every = list(world.uavs)  # a lost UAV's ticks count too
    n_periods = max(1, int(math.floor(spec.duration_s / world.period_s + 1e-9)))
    rows = []
    for _ in range(n_periods):
        rec = world.step()
        w, g = rec.with_uavs, rec.ground_only
        rows.append((rec.t_s, w.mgmc, g.mgmc, w.weak_links, g.weak_links, w.gmc, w.wcc))
    world.finish()  # the last plans collected (with a plan pool), as run_fast ends
    data = np.array(rows, dtype=np.float64)
    # A UAV's first tick loads or compiles the kernels: not an iteration time.
    steps = np.concatenate([np.asarray(u.cycle_wall_s[1:]) for u in every]) * 1e3
    counters: dict[str, int] = dict(world.fault_counts)
    if world.lost_at_period is not None:
        counters["uav_lost_at_period"] = world.lost_at_period
    for uav in world.uavs:
        for name in ("plans_made", "plans_used", "peers_dropped", "fixes_rejected"):
            counters[name] = counters.get(name, 0) + int(getattr(uav.core.counters, name))
    world.airspace_monitor.finish()
    outcome = MissionOutcome(
        spec=spec, t_s=data[:, 0], mgmc_with=data[:, 1], mgmc_ground=data[:, 2],
        weak_with=data[:, 3], weak_ground=data[:, 4], gmc_with=data[:, 5], wcc_with=data[:, 6],
        step_ms=steps, wall_s=time.perf_counter() - wall0,
        desired_weight=float(sc.desired_weight), counters=counters,
        airspace=airspace_summary(world.airspace_monitor, sc,
                                  [u.core.counters.as_dict() for u in world.uavs]))
    log.info("mission seed %d %s: mean mGMC %.4g (ground only %.4g), %.1f s wall", spec.seed,
             spec.planner, outcome.mean_mgmc, outcome.mean_mgmc_ground, outcome.wall_s)
    return outcome
