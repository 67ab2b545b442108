"""`relay-sim replay FILE.mcap [--planner P] [--out DIR]`: re-run a companion on what it saw.

FILE is a flight record of `relay-companion --record` (`relay-sim run` writes one per
companion, DIR/companion-<N>.mcap). The recorded inputs go, in the recorded order and at
the recorded times, into a fresh core through the same control cycle, in fast time
(`sitl_sim.harness.replay`), and every command, MAVLink frame and published plan is
compared with the recorded one. With the recorded planner and seed they are identical,
except where the recorded plan was cut by its deadline: those ticks are named, with the
command the full plan gives. The exit code is 0 when everything was reproduced or
explained so, 1 when something differs, 2 for a file that is not a flight record.

--planner P (another planner than the recorded one, e.g. exhaustive): every recorded
plan's inputs are solved by P too, and DIR/compare-P.csv holds, period by period, the
first command and the cost J_d (Eq. 26) of both, DIR/compare-P.json their summary.

DIR (default: FILE's folder, <FILE stem>-replay/) receives replay.json (the summary: what
was compared, what differed and why) and ticks.csv (every tick's command, recorded and
replayed).
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import statistics
import sys
from pathlib import Path

from protocol.links.cli import add_subcommand

__all__ = ["add_parser", "run", "replay_file", "summary", "comparison"]

log = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    from companion.control.planners import PLANNERS

    p = add_subcommand(sub, "replay", "re-run a companion's flight record and compare",
                       __doc__)
    p.add_argument("record", type=Path, metavar="FILE.mcap",
                   help="a flight record (relay-companion --record)")
    p.add_argument("--planner", choices=sorted(PLANNERS), default=None,
                   help="also solve every recorded plan with this planner and compare "
                        "(default: only the recorded planner)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default <FILE stem>-replay/ beside FILE)")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no summary")
    return p


def replay_file(path: Path, planner: str | None = None, *, progress: bool = False):
    """Replay one record; (its `FlightRecord`, the `ReplayResult`)."""
    from sitl_sim.harness.flight_record import FlightRecord
    from sitl_sim.harness.replay import Replay

    record = FlightRecord(path)
    alternative = planner if planner not in (None, record.policy.planner) else None
    replay = Replay(record, alternative=alternative)
    if not progress:
        return record, replay.run()
    from tqdm import tqdm

    total = sum(n for topic, n in record.counts().items() if topic != "/relay/meta")
    with tqdm(total=total, unit="msg", desc=f"replay UAV {record.uav_id}",
              file=sys.stderr) as bar:
        result = replay.run(progress=bar.update)
    return record, result


def _plain(x):
    return None if x is None else float(x)


def summary(record, result) -> dict:
    """replay.json: what was compared, what was reproduced, what differed and why."""
    period = float(record.meta["period_s"])
    by_status: dict[str, int] = {}
    for t in result.ticks:
        by_status[t.status] = by_status.get(t.status, 0) + 1
    plans: dict[str, int] = {}
    for p in result.plans:
        plans[p.status] = plans.get(p.status, 0) + 1

    def tick_row(t):
        return {"tick": result.index_of(t.tick_s, period), "t_s": t.tick_s,
                "recorded": t.recorded_u, "replayed": t.replayed_u, "full_plan": t.full_u,
                "source": t.recorded_source, "reason": t.reason}

    return {
        "record": str(record.path), "uav_id": result.uav_id, "planner": result.planner,
        "seed": record.policy.rng_seed, "exact": result.exact,
        "ticks": len(result.ticks), "commands": by_status,
        "cut": [tick_row(t) for t in result.ticks if t.status == "cut"],
        "differs": [tick_row(t) for t in result.ticks if t.status in ("differs", "missing")],
        "plans": plans,
        "plans_cut": [{"plan_for_s": p.plan_for_s, "status": p.status, "reason": p.reason}
                      for p in result.plans if p.cut],
        "plans_differ": [{"plan_for_s": p.plan_for_s, "reason": p.reason}
                         for p in result.plans if p.status == "differs"],
        "frames": {"compared": result.frames_compared,
                   "mismatched": result.frame_mismatches, "unmatched": result.frames_unmatched},
        "publications": {"compared": result.publications_compared,
                         "mismatched": result.publication_mismatches},
        "rng": {"checked": result.rng_checked, "resynced": result.rng_resynced},
        "counters": {"checked": result.counters_checked,
                     "mismatched": result.counter_mismatches},
        "gaps": result.gaps, "truncated": result.truncated, "errors": result.errors,
        "notes": result.notes,
    }


def comparison(record, result) -> tuple[list[dict], dict]:
    """The per-period rows of the alternative planner against the recorded one, and
    their summary."""
    period = float(record.meta["period_s"])
    rows = []
    for p in result.plans:
        alt, r = p.alternative, p.recorded
        if alt is None or "error" in r:
            continue
        ratio = alt["cost"] / r["cost"] if r["cost"] else None
        rows.append({
            "tick": result.index_of(p.plan_for_s, period), "plan_for_s": p.plan_for_s,
            "recorded_planner": r["planner"], "recorded_stop": r["stop_reason"],
            "recorded_evaluations": r["evaluations"], "recorded_u0": r["command_rad_s"],
            "recorded_cost": r["cost"], "alternative_planner": alt["planner"],
            "alternative_stop": alt["stop_reason"],
            "alternative_evaluations": alt["evaluations"],
            "alternative_u0": alt["command_rad_s"], "alternative_cost": alt["cost"],
            "alternative_ms": 1e3 * alt["wall_time_s"], "cost_ratio": ratio,
            "same_u0": alt["command_rad_s"] == r["command_rad_s"]})
    rec_costs = [r["recorded_cost"] for r in rows]
    alt_costs = [r["alternative_cost"] for r in rows]
    ratios = [r["cost_ratio"] for r in rows if r["cost_ratio"] is not None]
    summ = {
        "record": str(record.path), "uav_id": result.uav_id,
        "recorded_planner": result.planner, "alternative_planner": result.alternative,
        "periods": len(rows),
        "same_first_command": sum(r["same_u0"] for r in rows),
        "alternative_lower": sum(a < b for a, b in zip(alt_costs, rec_costs, strict=True)),
        "equal": sum(a == b for a, b in zip(alt_costs, rec_costs, strict=True)),
        "alternative_higher": sum(a > b for a, b in zip(alt_costs, rec_costs, strict=True)),
        "recorded_cost_mean": statistics.fmean(rec_costs) if rows else None,
        "alternative_cost_mean": statistics.fmean(alt_costs) if rows else None,
        "recorded_cost_median": statistics.median(rec_costs) if rows else None,
        "alternative_cost_median": statistics.median(alt_costs) if rows else None,
        "cost_ratio_mean": statistics.fmean(ratios) if ratios else None,
        "alternative_ms_median": statistics.median(r["alternative_ms"] for r in rows)
        if rows else None,
    }
    return rows, summ


def write_outputs(record, result, out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    period = float(record.meta["period_s"])
    written = [out / "replay.json", out / "ticks.csv"]
    written[0].write_text(json.dumps(summary(record, result), indent=2) + "\n")
    with open(written[1], "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["tick", "t_s", "source", "recorded_u_rad_s", "replayed_u_rad_s",
                    "full_plan_u_rad_s", "plan_for_s", "status", "reason"])
        for t in result.ticks:
            w.writerow([result.index_of(t.tick_s, period), repr(t.tick_s), t.recorded_source,
                        t.recorded_u, t.replayed_u, t.full_u, t.plan_for_s, t.status,
                        t.reason])
    if result.alternative is not None:
        rows, summ = comparison(record, result)
        csv_path = out / f"compare-{result.alternative}.csv"
        with open(csv_path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["tick"])
            w.writeheader()
            w.writerows(rows)
        json_path = out / f"compare-{result.alternative}.json"
        json_path.write_text(json.dumps(summ, indent=2) + "\n")
        written += [csv_path, json_path]
    return written


def format_summary(record, result, written) -> str:
    s = summary(record, result)
    c = s["commands"]
    lines = [f"relay-sim replay: UAV {result.uav_id}, planner {result.planner}, seed "
             f"{s['seed']}: {s['ticks']} ticks, {c.get('identical', 0)} commands identical, "
             f"{c.get('cut', 0)} from plans cut by their deadline, "
             f"{c.get('differs', 0) + c.get('missing', 0)} differ"]
    for t in s["cut"]:
        lines.append(f"  tick {t['tick']}: {t['reason']}")
    for t in s["differs"]:
        lines.append(f"  tick {t['tick']} DIFFERS: {t['reason']}")
    f = s["frames"]
    lines.append(f"  MAVLink frames: {f['compared']} compared, {len(f['mismatched'])} "
                 f"differ, {f['unmatched']} unmatched; plans and states: "
                 f"{s['publications']['compared']} compared, "
                 f"{len(s['publications']['mismatched'])} differ")
    resynced = s["rng"]["resynced"]
    after = {k: sum(r["after"] == k for r in resynced) for k in ("cut", "followed",
                                                                 "unexplained")}
    lines.append(f"  planner generator: {s['rng']['checked']} states checked, "
                 f"{len(resynced)} set back to the record's ({after['cut']} after a plan "
                 f"cut by its deadline, {after['followed']} after a plan followed from the "
                 f"record, {after['unexplained']} unexplained)" if resynced else
                 f"  planner generator: {s['rng']['checked']} states checked, all equal")
    if s["counters"]["checked"]:
        bad = s["counters"]["mismatched"]
        lines.append("  counters: equal to the final report's" if not bad else
                     f"  counters DIFFER: {bad}")
    for what in ("errors", "notes"):
        for text in s[what][:10]:
            lines.append(f"  {what[:-1]}: {text}")
    if s["gaps"]:
        lines.append(f"  {s['gaps']} events missing from the record (record_dropped)")
    if s["truncated"]:
        lines.append("  the record ends early (its writer was not closed)")
    if result.alternative is not None:
        _, cmp = comparison(record, result)
        if cmp["periods"]:
            lines.append(f"  {result.alternative} against {result.planner} over "
                         f"{cmp['periods']} periods: same first command in "
                         f"{cmp['same_first_command']}, J_d lower in "
                         f"{cmp['alternative_lower']}, equal in {cmp['equal']}, higher in "
                         f"{cmp['alternative_higher']}; mean J_d {cmp['alternative_cost_mean']:.6g}"
                         f" vs {cmp['recorded_cost_mean']:.6g}")
    lines.append("  written: " + ", ".join(str(p) for p in written))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    # The core logs the recorded flight's events again as it replays them: only with -v.
    core_log = logging.getLogger("companion")
    if not core_log.isEnabledFor(logging.DEBUG):
        core_log.setLevel(logging.WARNING)
    record, result = replay_file(args.record, args.planner, progress=not args.quiet)
    out = args.out or args.record.parent / f"{args.record.stem}-replay"
    written = write_outputs(record, result, Path(out))
    if not args.quiet:
        print(format_summary(record, result, written), file=sys.stderr)
    return 0 if result.exact else 1
