"""Benchmark of one UAV's whole NMPC iteration: problem build + plan (Sec. 5.2, Table 4).

Theory of operation. One iteration is what a companion does every control period
(0.5 s): `companion.control.planning.build_problem` from plain inputs (own state, previous
command, ground predictions and the other UAVs' shared trajectories at the horizon
times, the city's obstruction model), then the planner. Three settings:

- ``paper``: the paper's dynamic setting (Sec. 5.2): 3 UAVs, 12 ground vehicles and
  30 box buildings in a generated street-grid city 1 km across (`sitl_sim.citygen`),
  Table 2 parameters (M = 15, N_g = 15, N = 5, the 20 s horizon);
- ``paper_no_buildings``: the same scene with the buildings ignored (open space,
  Table 4's left column);
- ``paper_airspace``: the paper scene with the scenario command's airspace (keep-in
  250 m beyond the city, one no-fly zone, 50 m / 15 m separation from both peers),
  every candidate checked at every model sub-step (`companion.control.safety`);
- ``city``: 10 UAVs, 100 ground vehicles and 3,000 buildings in a 2 km city.

UAV 1 plans. The scene is frozen at the generated start: ground vehicles are
predicted at constant velocity along their street (a random speed of 2-15 m/s, the
traffic model's range), the other UAVs on a steady loiter circle from their start
states (their "shared plans"). Every iteration uses a fresh previous command and own
heading drawn from the seeded generator, so the figure is not one lucky tree.

Each figure is the median, over ``repeats`` repeats, of the mean wall time of the
iterations in a repeat (as many as fill about 100 ms), after warm-up iterations
(numba compilation or cache load excluded), on one core: numba is set to one
thread, and every kernel is serial anyway. The paper's Matlab figures for
comparison (Table 4): 0.29 s per iteration without buildings, 8.9 s with them.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from protocol.params import FleetParams, PlannerParams, RadioParams

__all__ = ["SETTINGS", "BenchScene", "make_scene", "iteration_ms", "bench_planner"]

log = logging.getLogger(__name__)

# name: (UAVs, ground vehicles, buildings, city side in metres, buildings obstruct,
#        airspace)
SETTINGS: dict[str, tuple[int, int, int, float, bool, bool]] = {
    "paper": (3, 12, 30, 1000.0, True, False),
    "paper_no_buildings": (3, 12, 30, 1000.0, False, False),
    "paper_airspace": (3, 12, 30, 1000.0, True, True),
    "city": (10, 100, 3000, 2000.0, True, False),
}


@dataclass(frozen=True)
class BenchScene:
    """Everything one planning UAV sees, frozen at one control step."""

    own_state: np.ndarray  # (4,)
    altitude_m: float
    ground_pos_m: np.ndarray  # (N + 1, m, 3) predictions at the horizon times
    other_tracks: tuple  # companion.control.planning.UavTrack of the other UAVs
    desired_weight: float
    radio: RadioParams
    fleet: FleetParams
    planner: PlannerParams
    obstruction: object | None
    airspace: object | None = None  # protocol.airspace.Airspace
    other_ids: tuple[int, ...] = ()


def make_scene(setting: str, seed: int = 0) -> BenchScene:
    """The frozen scene of ``setting`` (a key of SETTINGS), generated from ``seed``."""
    from sitl_sim.citygen import CityParams, generate_city

    if setting not in SETTINGS:
        raise ValueError(f"setting: expected one of {sorted(SETTINGS)}, got {setting!r}")
    n_uavs, n_ground, n_buildings, size_m, obstructs, airspace = SETTINGS[setting]
    rng = np.random.default_rng(seed)
    city = generate_city(CityParams(size_m=size_m, n_buildings=n_buildings, n_ground=n_ground,
                                    n_uavs=n_uavs, keep_in_margin_m=250.0 if airspace else None,
                                    n_no_fly=1 if airspace else 0), rng, seed=seed)
    return scene_from_scenario(city.scenario, rng, obstructs)


def scene_from_scenario(sc, rng: np.random.Generator, obstructs: bool) -> BenchScene:
    """UAV 1's frozen view of scenario ``sc``: the ground vehicles at constant velocity
    along a street axis (a speed in the traffic model's range, drawn from ``rng``), the
    other UAVs' shared plans a steady circle at +omega_max from their start states."""
    from companion.comms.obstruction import Obstruction
    from companion.control.fixed_wing import propagate
    from companion.control.planning import UavTrack, horizon_times_s
    from protocol.buildings import load_city

    fleet, planner = sc.fleet, sc.planner
    times = horizon_times_s(planner, 0.0)
    n_ground = len(sc.ground)
    start = np.array([g.position_m for g in sc.ground])
    axis = rng.integers(0, 2, size=n_ground)
    speed = rng.uniform(sc.traffic.speed_min_m_s, sc.traffic.speed_max_m_s, n_ground)
    vel = np.zeros((n_ground, 3))
    vel[np.arange(n_ground), axis] = speed * rng.choice([-1.0, 1.0], size=n_ground)
    ground = start[None] + vel[None] * times[:, None, None]

    tracks = []
    for u in sc.uavs[1:]:
        s0 = np.array([u.position_m[0], u.position_m[1], u.heading_rad,
                       fleet.max_turn_rate_rad_s])
        traj = propagate(s0, np.full(planner.horizon_len, fleet.max_turn_rate_rad_s),
                         planner.horizon_steps_s, fleet)
        pos = np.column_stack([traj[:, :2], np.full(len(traj), u.position_m[2])])
        tracks.append(UavTrack(times, pos))
    me = sc.uavs[0]
    own = np.array([me.position_m[0], me.position_m[1], me.heading_rad, 0.0])
    obstruction = Obstruction(load_city(sc)) if obstructs else None
    return BenchScene(own, float(me.position_m[2]), ground, tuple(tracks), sc.desired_weight,
                      sc.radio, fleet, planner, obstruction, sc.airspace,
                      tuple(u.id for u in sc.uavs[1:]))


def iteration_ms(scene: BenchScene, planner_name: str, rng: np.random.Generator, *,
                 build=None, plan=None) -> float:
    """Wall time (ms) of one whole iteration: build the problem from the scene, then plan.

    Timed: ``build`` (None: the production `companion.control.planning.build_problem`) and
    ``plan(planner, problem, rng)`` (None: the plan method of the production planner
    class of ``planner_name``, e.g. `companion.control.planners.ga.GaPlanner.plan`).
    """
    from companion.control.planners import make_planner
    from companion.control.planning import PlanInputs, build_problem

    grid_levels = int(round(scene.fleet.max_turn_rate_rad_s / scene.fleet.turn_rate_step_rad_s))
    prev = float(rng.integers(-grid_levels, grid_levels + 1)) * scene.fleet.turn_rate_step_rad_s
    own = scene.own_state.copy()
    own[2] = rng.uniform(-np.pi, np.pi)
    own[3] = prev
    planner = make_planner(planner_name)
    build = build_problem if build is None else build
    plan = type(planner).plan if plan is None else plan
    t0 = time.perf_counter()
    problem = build(PlanInputs(
        own_state_enu=own, previous_command_rad_s=prev, altitude_m=scene.altitude_m,
        ground_enu_m=scene.ground_pos_m, peer_tracks=scene.other_tracks,
        desired_weight=scene.desired_weight, radio=scene.radio, fleet=scene.fleet,
        planner=scene.planner, obstruction=scene.obstruction, airspace=scene.airspace,
        own_id=1, peer_ids=scene.other_ids,
    ))
    plan(planner, problem, rng)
    return (time.perf_counter() - t0) * 1e3


def bench_planner(
    repeats: int = 5, seed: int = 0, repeat_ms: float = 100.0,
    callables: dict | None = None,
) -> dict[str, dict[str, float]]:
    """Median ms per NMPC iteration: {"ga_ms": {setting: ms}, "exhaustive_ms": {...}}.

    ``callables`` {"ga_ms": (build, plan), ...} are the functions timed (None: the
    production ones, `iteration_ms`'s defaults).

    Each of the ``repeats`` timed repeats runs enough iterations to last about
    ``repeat_ms`` (at least one) and yields their mean; the figure is the median over
    the repeats, which keeps a busy machine's stalls out of it.
    """
    import numba

    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"repeats: must be an integer >= 1, got {repeats!r}")
    if not repeat_ms > 0:
        raise ValueError(f"repeat_ms: must be > 0, got {repeat_ms!r}")
    numba.set_num_threads(1)
    out: dict[str, dict[str, float]] = {"ga_ms": {}, "exhaustive_ms": {}}
    for setting in SETTINGS:
        scene = make_scene(setting, seed)
        for name, key in (("ga", "ga_ms"), ("exhaustive", "exhaustive_ms")):
            build, plan = (callables or {}).get(key, (None, None))
            rng = np.random.default_rng(seed)

            def one(scene=scene, rng=rng, name=name, build=build, plan=plan) -> float:
                return iteration_ms(scene, name, rng, build=build, plan=plan)

            first = one()  # warm-up: JIT compile or cache load
            warm = one()
            per_repeat = max(1, int(repeat_ms / max(min(first, warm), 1e-3)))
            means = [float(np.mean([one() for _ in range(per_repeat)]))
                     for _ in range(repeats)]
            out[key][setting] = float(np.median(means))
            log.info("%s %s: median %.3f ms (%d repeats x %d iterations)", name, setting,
                     out[key][setting], repeats, per_repeat)
    return out
