"""What a mission leaves behind, whether it ran as processes (`run`) or in fast time (`fast`).

Theory of operation. Both modes end in one `MissionResult`: the scenario, the options,
the recorder's `PeriodRecord` series (true metrics every control period, with the UAVs
and for the ground nodes alone), the final network, every UAV's command arrival times,
every companion's diagnostics from its CompanionReports (`UavDiagnostics`: counters,
peers used, link state) and free-form extras (child exit codes, wall time). `summary`
turns it into the JSON contract, and `write_outputs` into the output folder:

    summary.json     duration_s; uavs [{id, commands_sent, max_command_gap_s, ...}];
                     mean_mgmc_with_uavs, mean_mgmc_ground_only, mean_weak_links_with_uavs,
                     mean_weak_links_ground_only (and GMC / WCC means, jitter, extras);
                     diagnostics {id: {reports, peers_seen, max_peers, link, ticks,
                     plans_made, plan_conflicts, plans_substituted, inputs_shed,
                     counters, ...}}
    timeseries.csv   t_s, gmc / wcc / mgmc / beta / weak_links with and without UAVs, and
                     every UAV's position
    map.png, metrics.png   (`sitl_sim.harness.plots`)

The CLI options the two subcommands share are defined here too (`add_common_arguments`).
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from protocol.errors import ProtocolError
from sitl_sim.harness.diagnostics import UavDiagnostics
from sitl_sim.harness.recorder import CommandStats, PeriodRecord, command_stats, series_means
from sitl_sim.scenarios import add_scenario_argument

if TYPE_CHECKING:
    from companion.comms.network import NetworkEval
    from protocol.buildings import City
    from protocol.scenario import Scenario
    from sitl_sim.harness.plot_workers import PlotWorkers

__all__ = [
    "AUTOPILOT_CHOICES",
    "MissionResult",
    "summary",
    "timeseries_rows",
    "write_timeseries_csv",
    "write_outputs",
    "format_summary",
    "add_common_arguments",
    "default_out_dir",
    "planner_seed",
    "PLANNER_CHOICES",
]

log = logging.getLogger(__name__)

PLANNER_CHOICES = ("ga", "exhaustive", "random", "loiter", "none")
AUTOPILOT_CHOICES = ("ardupilot", "px4")  # relay-sitl --profile, relay-companion --autopilot

_METRIC_FIELDS = ("gmc", "wcc", "mgmc", "beta", "weak_links")


@dataclass(eq=False)
class MissionResult:
    """One finished mission, in either mode."""

    mode: str  # "run" or "fast"
    scenario: Scenario
    duration_s: float
    seed: int
    planner: str
    records: list[PeriodRecord]
    command_arrivals_s: dict[int, np.ndarray]  # UAV id -> arrival times, mission clock
    final_network: NetworkEval | None = None
    extras: dict[str, Any] = field(default_factory=dict)
    # The expected interval between commands: the control period (ArduPlane, one per
    # tick), or the setpoint period (PX4, streamed between ticks).
    command_period_s: float | None = None
    # UAV id -> what its companion reported (`sitl_sim.harness.diagnostics`).
    diagnostics: dict[int, UavDiagnostics] = field(default_factory=dict)

    @property
    def uav_ids(self) -> tuple[int, ...]:
        return tuple(u.id for u in self.scenario.uavs)

    @property
    def ground_ids(self) -> tuple[str, ...]:
        return tuple(g.id for g in self.scenario.ground)

    @property
    def scenario_name(self) -> str:
        return self.scenario.name or Path(self.scenario.source).stem

    @property
    def control_period_s(self) -> float:
        return self.scenario.planner.control_period_s

    @property
    def command_interval_s(self) -> float:
        return self.command_period_s or self.control_period_s

    def command_stats(self) -> dict[int, CommandStats]:
        return {uid: command_stats(self.command_arrivals_s.get(uid, ()),
                                   self.command_interval_s) for uid in self.uav_ids}

    def means(self) -> dict[str, float]:
        return series_means(self.records)


def _finite_or_none(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def summary(result: MissionResult) -> dict[str, Any]:
    """The summary.json object of ``result``."""
    stats = result.command_stats()
    period = result.command_interval_s
    jitters = []
    for uid in result.uav_ids:
        t = np.sort(np.asarray(result.command_arrivals_s.get(uid, ()), dtype=float))
        if len(t) > 1:
            jitters.append(np.abs(np.diff(t) - period))
    pooled = np.concatenate(jitters) if jitters else np.zeros(0)
    out: dict[str, Any] = {
        "mode": result.mode,
        "scenario": str(result.scenario.source),
        "scenario_name": result.scenario_name,
        "seed": result.seed,
        "planner": result.planner,
        "metric": result.scenario.planner.metric,
        "horizon_steps_s": list(result.scenario.planner.horizon_steps_s),
        "desired_weight": result.scenario.desired_weight,
        "control_period_s": result.control_period_s,
        "command_period_s": period,
        "duration_s": result.duration_s,
        "periods": len(result.records),
        "uavs": [{"id": uid, **stats[uid].to_json()} for uid in result.uav_ids],
        "command_jitter_p99_s": float(np.percentile(pooled, 99)) if len(pooled) else None,
        "command_jitter_max_s": float(pooled.max()) if len(pooled) else None,
    }
    out.update({k: _finite_or_none(v) for k, v in result.means().items()})
    out["diagnostics"] = {str(uid): d.to_json() for uid, d in sorted(result.diagnostics.items())}
    out.update(result.extras)
    return out


def timeseries_rows(result: MissionResult) -> tuple[list[str], list[list[float]]]:
    """CSV header and rows: one row per control period."""
    header = ["t_s"]
    for side in ("with_uavs", "ground_only"):
        header += [f"{name}_{side}" for name in _METRIC_FIELDS]
    for uid in result.uav_ids:
        header += [f"uav{uid}_x_m", f"uav{uid}_y_m", f"uav{uid}_z_m"]
    rows = []
    for r in result.records:
        row: list[float] = [r.t_s]
        for side in (r.with_uavs, r.ground_only):
            row += [getattr(side, name) for name in _METRIC_FIELDS]
        row += [float(v) for v in r.uav_pos_m.ravel()]
        rows.append(row)
    return header, rows


def write_timeseries_csv(result: MissionResult, path: Path | str) -> Path:
    header, rows = timeseries_rows(result)
    out = Path(path)
    with open(out, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(header)
        for row in rows:
            w.writerow([f"{v:.6g}" if isinstance(v, float) else v for v in row])
    return out


def write_outputs(result: MissionResult, out_dir: Path | str, city: City | None = None,
                  *, plots: bool = True, plotter: PlotWorkers | None = None
                  ) -> dict[str, Any]:
    """Write summary.json, timeseries.csv and (``plots``) map.png and metrics.png, drawn
    by ``plotter``'s warm worker processes if given, else inline."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    drawing = None
    if plots:
        if city is None:
            from protocol.buildings import load_city

            city = load_city(result.scenario)
        if plotter is not None:  # the workers draw while the files below are written
            drawing = plotter.draw_async(result, city, out)
    summ = summary(result)
    (out / "summary.json").write_text(json.dumps(summ, indent=2) + "\n", encoding="utf-8")
    write_timeseries_csv(result, out / "timeseries.csv")
    if drawing is not None:
        drawing.result()
    elif plots:
        from sitl_sim.harness.plots import figure_jobs

        for fn, args in figure_jobs(result, city, out):
            fn(*args)
    log.info("mission outputs written to %s", out)
    return summ


def _fmt(x: float | None, spec: str = ".4g") -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else \
        format(x, spec)


def format_summary(summ: dict[str, Any], out_dir: Path | str | None) -> str:
    """The short console summary that ends a mission."""
    lines = [
        f"mission {summ['scenario_name']} ({summ['mode']}, planner {summ['planner']}, "
        f"seed {summ['seed']}): {summ['duration_s']:g} s, {summ['periods']} periods",
        f"  mean mGMC     with UAVs {_fmt(summ['mean_mgmc_with_uavs'])}   ground only "
        f"{_fmt(summ['mean_mgmc_ground_only'])}",
        f"  weak links    with UAVs {_fmt(summ['mean_weak_links_with_uavs'], '.3g')}   "
        f"ground only {_fmt(summ['mean_weak_links_ground_only'], '.3g')}",
    ]
    for u in summ["uavs"]:
        lines.append(f"  UAV {u['id']}: {u['commands_sent']} commands, max gap "
                     f"{_fmt(u['max_command_gap_s'], '.3f')} s, jitter p99 "
                     f"{1e3 * u['jitter_p99_s']:.1f} ms")
    if "exit_codes" in summ:
        codes = summ["exit_codes"]
        bad = {k: v for k, v in codes.items() if v != 0}
        lines.append(f"  processes: {len(codes)} exited, "
                     + ("all with 0" if not bad else f"non-zero: {bad}"))
    if out_dir is not None:
        lines.append(f"  output: {Path(out_dir).resolve()}")
    return "\n".join(lines)


def planner_seed(mission_seed: int, uav_id: int) -> int:
    """The planner seed of UAV ``uav_id`` in a mission of seed ``mission_seed``.

    `run` passes it to each relay-companion (``--seed``) and `fast` seeds each core with
    it, so a UAV's planner draws the same numbers in both modes.
    """
    return int(mission_seed) * 256 + int(uav_id)


def default_out_dir(mode: str, now: _dt.datetime | None = None) -> Path:
    """``runs/<YYYYmmdd-HHMMSS>-<mode>/`` under the working directory."""
    stamp = (now or _dt.datetime.now()).strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{stamp}-{mode}"


def check_out_dir(path: Path | str) -> Path:
    """--out: a folder, or a path where one can be made; checked before a mission flies,
    so that a file in the way costs a one-line error, not the mission."""
    out = Path(path)
    for p in (out, *out.parents):
        if p.exists():
            if not p.is_dir():
                raise ProtocolError("--out", f"{p} exists and is not a folder")
            break
    return out


def _positive_seconds(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return x


def add_common_arguments(p: argparse.ArgumentParser, *, default_duration_s: float) -> None:
    """SCENARIO --duration --out --seed --planner --autopilot, shared by `run` and `fast`."""
    add_scenario_argument(p)
    p.add_argument("--duration", type=_positive_seconds, default=default_duration_s,
                   metavar="S", help=f"mission length in seconds (default {default_duration_s:g})")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default runs/<timestamp>-<mode>/)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the ground traffic and the planners (default 0)")
    p.add_argument("--planner", choices=PLANNER_CHOICES, default="ga",
                   help="trajectory planner of every UAV (default ga)")
    p.add_argument("--autopilot", choices=AUTOPILOT_CHOICES, default="ardupilot",
                   help="the autopilot flown: relay-sitl's ArduPlane profile (GUIDED, roll "
                        "commands) or its PX4 profile (OFFBOARD, attitude and thrust "
                        "setpoints streamed at 20 Hz); default ardupilot")
