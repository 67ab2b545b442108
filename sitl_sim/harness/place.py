"""`relay-sim place [SCENARIO] --metric gmc|wcc|mgmc`: static relay placement (Sec. 4.1).

Places the scenario's UAVs (or --uavs N of them) over its ground vehicles and city,
minimising J_GMC, J_WCC or J_mGMC (Eqs. 9-16) of the minimum spanning tree over all
nodes, by particle swarm optimisation. beta of J_mGMC (Eq. 14) is that of the
scenario's given network (its UAVs as given, or the ground vehicles alone when it has
none) and is held fixed while optimising (PAPER-NOTES).

--method chooses the search:

    multistart   (default) swarms of the common PSO form on a ring topology,
                 restarted when they stall, until --evaluations (100,000) are spent,
                 then a local polish (`companion.placement.multistart`). Global: it finds the
                 optimum of a dense search where the paper's one swarm stops short.
                 --particles: per swarm (60)
    pso-paper    one swarm of Eq. 17 exactly as printed, r1 on the inertia
                 (`companion.placement.pso`), as in the paper's experiments: --particles (100)
                 and --iterations (300)

The search box spans the scenario's horizontal extent (ground vehicles, UAVs and
buildings) plus --margin-m (100 m) on each side, from the minimum UAV altitude of
Eq. 7 (radio.min_uav_altitude_m) up to --max-altitude-m (300 m). Unless
--random-start is given and when exactly the scenario's number of UAVs is placed,
their given positions (clipped into the box) are one particle of the initial swarm,
so the result is never worse than the given placement moved into the box.

With --json, stdout is ONE object:

    uavs           [{"id": ..., "position_m": [x, y, z]}, ...] the placed UAVs; with
                   --uavs N, the first N of the scenario's ids, then the lowest free ids
    before, after  {gmc, wcc, mgmc, beta}: "before" at the scenario's given positions,
                   "after" at the placed ones; mgmc at the fixed beta, beta each
                   network's own count of weak links (Eq. 14)
    metric, mgmc_beta, seed, search_box_m {lower_m, upper_m},
    method         "multistart" or "pso-paper"
    evaluations    placements scored by the search
    search         {particles, evaluations, wall_time_s, stop_reason, and
                    for multistart: swarms, evaluation_budget;
                    for pso-paper: iterations, r1_on_inertia}

Without --json a progress bar runs on stderr and a report goes to stdout. -o FILE
writes the scenario with the placed UAVs. Bad input prints one error line, exit 2.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from protocol.errors import ProtocolError
from protocol.links.cli import add_subcommand
from sitl_sim.scenarios import add_scenario_argument

if TYPE_CHECKING:
    import numpy as np

    from companion.comms.network import NetworkEval
    from companion.placement.static import PlacementResult
    from protocol.buildings import City
    from protocol.scenario import Scenario, UavSpec

__all__ = ["add_parser", "run", "search_box_m", "placed_uavs", "placement_json"]

log = logging.getLogger(__name__)

_METRICS = ("gmc", "wcc", "mgmc")
_MAX_UAV_ID = 255  # MAVLink system ids


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_subcommand(sub, "place",
                       "place relay UAVs statically by particle swarm optimisation (Sec. 4.1)",
                       __doc__)
    add_scenario_argument(p)
    p.add_argument("--metric", default=None, metavar="{gmc,wcc,mgmc}",
                   help="the metric to minimise (default: the scenario's planner.metric)")
    p.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--method", default="multistart", metavar="{multistart,pso-paper}",
                   help="the search: multistart (default; restarted ring swarms and a "
                        "polish, global) or pso-paper (one swarm of Eq. 17 as printed)")
    p.add_argument("--particles", type=int, default=None,
                   help="swarm size K (default: 60 per multistart swarm, 100 for pso-paper)")
    p.add_argument("--iterations", type=int, default=None,
                   help="pso-paper: iterations (default 300)")
    p.add_argument("--evaluations", type=int, default=None,
                   help="multistart: placements scored in all (default 100,000)")
    p.add_argument("--uavs", type=int, default=None,
                   help="number of UAVs to place (default: the scenario's count)")
    p.add_argument("--margin-m", type=float, default=100.0,
                   help="search box margin around the scenario's extent (default 100)")
    p.add_argument("--max-altitude-m", type=float, default=300.0,
                   help="top of the search box (default 300)")
    p.add_argument("--random-start", action="store_true",
                   help="do not seed the swarm with the scenario's given UAV positions")
    p.add_argument("-o", "--output", default=None,
                   help="write the scenario with the placed UAVs to this file")
    return p


def search_box_m(
    scenario: Scenario, city: City, margin_m: float, max_altitude_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) corners: the horizontal extent plus ``margin_m``, z from Eq. 7's floor."""
    import numpy as np

    if not (np.isfinite(margin_m) and margin_m >= 0):
        raise ProtocolError("--margin-m", f"must be a finite number >= 0, got {margin_m:g}")
    z_min = scenario.radio.min_uav_altitude_m
    if not (np.isfinite(max_altitude_m) and max_altitude_m > z_min):
        raise ProtocolError("--max-altitude-m", f"must be above the minimum UAV altitude "
                            f"radio.min_uav_altitude_m = {z_min:g} m, got {max_altitude_m:g}")
    bb = city.building_bounds_m
    xy = [np.array([g.position_m[:2] for g in scenario.ground]).reshape(-1, 2),
          np.array([u.position_m[:2] for u in scenario.uavs]).reshape(-1, 2),
          bb[:, [0, 1]], bb[:, [3, 4]]]
    pts = np.concatenate(xy)
    if len(pts) == 0:
        raise ProtocolError("scenario", "has no ground vehicles, UAVs or buildings to span "
                            "a search box")
    lower = np.r_[pts.min(axis=0) - margin_m, z_min]
    upper = np.r_[pts.max(axis=0) + margin_m, max_altitude_m]
    return lower, upper


def placed_uavs(scenario: Scenario, positions_m: np.ndarray) -> tuple[UavSpec, ...]:
    """UavSpecs of the placed positions: the scenario's first ids and headings, then new ids."""
    from protocol.scenario import UavSpec

    n = len(positions_m)
    kept = list(scenario.uavs[:n])
    used = {u.id for u in kept}
    free = (i for i in range(1, _MAX_UAV_ID + 1) if i not in used)
    specs = []
    for k in range(n):
        pos = tuple(float(c) for c in positions_m[k])
        if k < len(kept):
            specs.append(UavSpec(kept[k].id, pos, kept[k].heading_rad))
        else:
            specs.append(UavSpec(next(free), pos, 0.0))
    return tuple(specs)


def _metrics_json(net: NetworkEval) -> dict[str, Any]:
    return {"gmc": net.gmc, "wcc": net.wcc, "mgmc": net.mgmc, "beta": net.beta}


def _search_json(result: PlacementResult, params: Any) -> dict[str, Any]:
    res = result.search
    out: dict[str, Any] = {"particles": params.particles, "evaluations": res.evaluations,
                           "wall_time_s": res.wall_time_s, "stop_reason": res.stop_reason}
    if result.method == "multistart":
        out |= {"swarms": res.swarms, "evaluation_budget": params.evaluations}
    else:
        out |= {"iterations": res.iterations, "r1_on_inertia": params.r1_on_inertia}
    return out


def placement_json(
    uavs: tuple[UavSpec, ...], before: NetworkEval, result: PlacementResult, seed: int,
    params: Any,
) -> dict[str, Any]:
    """The --json object (see the module docstring); ``params`` those of the search."""
    return {
        "uavs": [{"id": u.id, "position_m": list(u.position_m)} for u in uavs],
        "before": _metrics_json(before),
        "after": _metrics_json(result.network),
        "metric": result.metric,
        "mgmc_beta": result.beta,
        "seed": seed,
        "search_box_m": {"lower_m": result.lower_m.tolist(),
                         "upper_m": result.upper_m.tolist()},
        "method": result.method,
        "evaluations": result.evaluations,
        "search": _search_json(result, params),
    }


def _format_report(scenario: Scenario, uavs: tuple[UavSpec, ...], before: NetworkEval,
                   result: PlacementResult) -> str:
    lo, hi = result.lower_m, result.upper_m
    lines = [
        f"scenario {scenario.name or '(unnamed)'} ({scenario.source})",
        f"  minimising J_{result.metric.upper() if result.metric != 'mgmc' else 'mGMC'}; "
        f"beta = {result.beta} fixed from the given network, W_d = "
        f"{scenario.desired_weight:.6g}",
        f"  search box x [{lo[0]:.1f}, {hi[0]:.1f}] y [{lo[1]:.1f}, {hi[1]:.1f}] "
        f"z [{lo[2]:.1f}, {hi[2]:.1f}] m",
        f"  method {result.method}: {_search_line(result)}, {result.evaluations:,} "
        f"evaluations, {result.wall_time_s:.2f} s ({result.search.stop_reason})",
        "",
        "placed UAVs (ENU m):",
    ]
    for u in uavs:
        x, y, z = u.position_m
        lines.append(f"  uav {u.id:>3}  x {x:9.2f}  y {y:9.2f}  z {z:7.2f}")
    lines.append("")
    lines.append(f"  {'':8}{'J_GMC':>12}{'J_WCC':>12}{'J_mGMC':>12}{'beta':>6}")
    for label, net in (("before", before), ("after", result.network)):
        lines.append(f"  {label:8}{net.gmc:12.6g}{net.wcc:12.6g}{net.mgmc:12.6g}{net.beta:6d}")
    return "\n".join(lines)


def _search_line(result: PlacementResult) -> str:
    if result.method == "multistart":
        return f"{result.search.swarms} swarms and a polish"
    return f"one swarm, {result.search.iterations} iterations"


def _rebased(obj: dict, base_dir: Path, out_dir: Path) -> dict:
    """Relative building file paths rewritten relative to the output file's directory."""
    for b in obj["buildings"]:
        for key in ("mesh", "geojson", "cityjson"):
            if key in b and not Path(b[key]).is_absolute():
                b[key] = os.path.relpath((base_dir / b[key]).resolve(), out_dir.resolve())
    return obj


def _write_scenario(scenario: Scenario, uavs: tuple[UavSpec, ...], output: str) -> None:
    from protocol.scenario import parse_scenario, scenario_to_json

    out = Path(output)
    obj = _rebased(scenario_to_json(replace(scenario, uavs=uavs)), scenario.base_dir,
                   out.parent)
    parse_scenario(obj, base_dir=out.parent)  # never write a file the loader would refuse
    try:
        out.write_text(json.dumps(obj, indent=2) + "\n", encoding="utf-8")
    except OSError as exc:
        raise ProtocolError("--output", f"cannot write {out}: {exc.strerror}") from None
    log.info("wrote %s with %d placed UAVs", out, len(uavs))


def _search_params(args: argparse.Namespace):
    """MultistartParams or PsoParams from --method and its flags."""
    from companion.placement.multistart import MultistartParams, with_budget
    from companion.placement.pso import PsoParams
    from companion.placement.static import METHODS

    if args.method not in METHODS:
        raise ProtocolError("--method", f"must be one of {list(METHODS)}, got {args.method!r}")
    flags = {"multistart": ("particles", "evaluations"), "pso-paper": ("particles", "iterations")}
    for name in ("iterations", "evaluations"):
        if getattr(args, name) is not None and name not in flags[args.method]:
            raise ProtocolError(f"--{name}", f"does not apply to --method {args.method}")
    try:
        if args.method == "pso-paper":
            overrides = {k: getattr(args, k) for k in ("particles", "iterations")
                         if getattr(args, k) is not None}
            return PsoParams(**overrides)
        params = MultistartParams() if args.particles is None else \
            MultistartParams(particles=args.particles)
        if args.evaluations is not None:
            if args.evaluations < 10 * params.particles:
                raise ProtocolError("evaluations", f"must be at least 10 x --particles = "
                                                   f"{10 * params.particles}, got "
                                                   f"{args.evaluations}")
            params = with_budget(params, args.evaluations)
        return params
    except ProtocolError as exc:
        raise ProtocolError(f"--{exc.path}", exc.message) from None


def run(args: argparse.Namespace) -> int:
    import numpy as np
    from tqdm import tqdm

    from companion.comms.obstruction import Obstruction
    from companion.placement.static import place_relays
    from protocol.buildings import load_city
    from protocol.scenario import load_scenario
    from sitl_sim.harness.evaluate import evaluate_scenario

    if args.metric is not None and args.metric not in _METRICS:
        raise ProtocolError("--metric", f"must be one of {list(_METRICS)}, got {args.metric!r}")
    if args.seed < 0:
        raise ProtocolError("--seed", f"must be >= 0, got {args.seed}")
    if args.uavs is not None and not 1 <= args.uavs <= _MAX_UAV_ID:
        raise ProtocolError("--uavs", f"must be in [1, {_MAX_UAV_ID}], got {args.uavs}")
    params = _search_params(args)

    scenario = load_scenario(args.scenario)
    metric = args.metric or scenario.planner.metric
    n_uavs = len(scenario.uavs) if args.uavs is None else args.uavs
    if n_uavs == 0:
        raise ProtocolError("uavs", "the scenario has no UAVs; give --uavs N to place N")
    if not scenario.ground:
        raise ProtocolError("ground", "the scenario has no ground vehicles to relay for")
    city = load_city(scenario)
    obstruction = Obstruction(city)
    lower, upper = search_box_m(scenario, city, args.margin_m, args.max_altitude_m)

    ev = evaluate_scenario(scenario, obstruction)
    before = ev.network if scenario.uavs else ev.ground_only
    given = np.array([u.position_m for u in scenario.uavs], dtype=np.float64).reshape(-1, 3)
    ground = np.array([g.position_m for g in scenario.ground], dtype=np.float64)

    multistart = args.method == "multistart"
    total = params.evaluations if multistart else params.iterations
    with tqdm(total=total, desc=f"{args.method} J_{metric}", unit="ev" if multistart else "it",
              file=sys.stderr, disable=args.json, leave=False) as bar:

        def progress(done: int, best: float) -> None:
            bar.update(done - bar.n if multistart else 1)  # evaluations, or one iteration
            bar.set_postfix_str(f"best {best:.6g}", refresh=False)

        result = place_relays(
            ground, n_uavs, lower, upper, scenario.radio, obstruction,
            scenario.desired_weight, metric, params, np.random.default_rng(args.seed),
            beta=before.beta, initial_uav_m=given, seed_initial=not args.random_start,
            callback=progress,
        )
    uavs = placed_uavs(scenario, result.uav_positions_m)
    if args.output is not None:
        _write_scenario(scenario, uavs, args.output)
    if args.json:
        print(json.dumps(placement_json(uavs, before, result, args.seed, params)))
    else:
        print(_format_report(scenario, uavs, before, result))
    return 0
