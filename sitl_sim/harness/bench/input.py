"""`relay-sim bench input`: how many ground fixes one companion ingests per second.

One `CompanionCore` (the sample scenario, sitl_sim/scenarios/default.json: 12 ground
vehicles) is fed ``rounds`` rounds of genuine GroundFix payloads, one per vehicle every
0.5 s of stamp time, each vehicle driving at 5 m/s, through ``on_fix``: the strict
decode (`protocol.messages`), the key and id checks, the ENU conversion about the
scenario origin, the sequence guard and the tracker's predict, gate and update. The
payloads are encoded beforehand; the receive time of each fix is its stamp. The
figure is the median over ``repeats`` fresh cores after one warm-up run (kernels
compiled or loaded), on one core:

    fixes_per_s            fixes through on_fix per second
    decode_us_per_fix      of which: decoding alone (decode_as), microseconds
    tracker_us_per_fix     of which: the tracker's update alone, microseconds
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np

__all__ = ["bench_input", "SCENARIO"]

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "default.json"
_T0 = 1.7e9  # UNIX stamp of the first round


def _payloads(scenario, rounds: int) -> list[tuple[str, bytes, float]]:
    from protocol import keys
    from protocol.geodesy import geodetic_from_enu
    from protocol.messages import GroundFix, encode

    out = []
    for k in range(rounds):
        t = _T0 + 0.5 * k
        for i, g in enumerate(scenario.ground):
            e = g.position_m[0] + 2.5 * k * (1 if i % 2 else -1)
            lat, lon, alt = geodetic_from_enu(e, g.position_m[1], 0.0, scenario.origin)
            fix = GroundFix(g.id, float(lat), float(lon), float(alt), 3.0, k, t)
            out.append((keys.ground_gps("default", g.id), encode(fix), t))
    return out


def _median_rate(fn, n: int, repeats: int) -> float:
    """Median items per second of ``fn()`` (which handles ``n`` items) over repeats."""
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        rates.append(n / (time.perf_counter() - t0))
    return statistics.median(rates)


def bench_input(repeats: int = 5, rounds: int = 400) -> dict:
    from companion.core import CompanionCore, CorePolicy
    from companion.tracking.tracker import Tracker
    from protocol.messages import GroundFix, decode_as
    from protocol.scenario import load_scenario

    scenario = load_scenario(SCENARIO)
    config = CorePolicy(uav_id=1, planner="none")
    items = _payloads(scenario, rounds)

    def through_core() -> None:
        core = CompanionCore(scenario, config, rng=np.random.default_rng(0), start_s=_T0)
        for key, payload, t in items:
            core.on_fix(key, payload, t)
        c = core.counters
        if c.fixes_accepted + c.fixes_rejected != len(items):  # the benchmark measures
            raise RuntimeError(f"bench input: fixes lost: {c}")  # the whole path, or nothing

    def decode_only() -> None:
        for _, payload, _ in items:
            decode_as(GroundFix, payload)

    fixes = [(decode_as(GroundFix, p), t) for _, p, t in items]
    positions = [(f.id, f.stamp_s, (1.0 * f.seq, 2.0 * f.seq, 0.0), f.accuracy_m)
                 for f, _ in fixes]

    def tracker_only() -> None:
        tracker = Tracker(config.tracker)
        for vehicle_id, stamp_s, pos, accuracy_m in positions:
            tracker.update(vehicle_id, stamp_s, pos, accuracy_m)

    for fn in (through_core, decode_only, tracker_only):  # warm-up: kernels, caches
        fn()
    n = len(items)
    return {
        "fixes_per_s": _median_rate(through_core, n, repeats),
        "decode_us_per_fix": 1e6 / _median_rate(decode_only, n, repeats),
        "tracker_us_per_fix": 1e6 / _median_rate(tracker_only, n, repeats),
    }
