"""`relay-ground`: publish simulated ground-vehicle GPS fixes and truth over Zenoh.

    relay-ground --scenario FILE [--fleet NAME] [--zenoh-connect EP] [--zenoh-listen EP]
                 [--rate-hz R] [--noise-m S] [--seed S] [--duration S] [--speedup K]

The shell around `GroundPublisher`: it maps the flags onto the scenario's traffic
parameters, opens a Zenoh `protocol.links.bus.ZenohBus` (``--zenoh-config`` JSON5 file,
then the mode and endpoint flags; giving an endpoint turns multicast scouting off,
`protocol.links.zenoh_config`), publishes on it, and waits for each scheduled epoch on
the monotonic clock. Deadlines are absolute
(start + t / speedup), so the rate does not drift; a late tick publishes everything due
with its scheduled stamp. SIGINT or SIGTERM ends the run after the current tick and
closes the session (exit 0); a second signal exits at once. Bad input (scenario, flag
values) prints one line and exits 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
import threading
import time
from collections.abc import Callable

from protocol import keys
from protocol.errors import ProtocolError
from protocol.links import cli as console
from protocol.links.bus import Bus, ZenohBus

__all__ = ["build_parser", "traffic_from_args", "BusSink", "serve", "run", "main"]

log = logging.getLogger(__name__)


def build_parser() -> argparse.ArgumentParser:
    p = console.Parser(prog="relay-ground", description=__doc__)
    p.add_argument("--scenario", required=True, help="scenario file (format v1)")
    console.add_fleet(p)
    console.add_zenoh_options(p)
    p.add_argument("--rate-hz", type=float, default=None,
                   help="GPS fix rate (default: the scenario's traffic.gps_rate_hz)")
    p.add_argument("--truth-rate-hz", type=float, default=None,
                   help="ground-truth rate (default: the GPS rate)")
    p.add_argument("--noise-m", type=float, default=None,
                   help="GPS sigma per horizontal axis (default: traffic.gps_noise_m)")
    p.add_argument("--dropout-prob", type=float, default=None,
                   help="probability of a missing fix (default: traffic.gps_dropout_prob)")
    p.add_argument("--outlier-prob", type=float, default=None,
                   help="probability of an outlier fix (default: traffic.gps_outlier_prob)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the traffic (0)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S simulated seconds (default: run until signalled)")
    p.add_argument("--speedup", type=float, default=1.0, metavar="K",
                   help="simulated seconds per wall-clock second (default 1)")
    p.add_argument("--summary-s", type=float, default=10.0,
                   help="wall-clock seconds between summary log lines (default 10)")
    console.add_verbosity(p, quiet=True)
    return p


def traffic_from_args(base, args: argparse.Namespace):
    """The scenario's TrafficParams with the flags' overrides (validated)."""
    overrides = {
        "gps_rate_hz": ("--rate-hz", args.rate_hz),
        "gps_noise_m": ("--noise-m", args.noise_m),
        "gps_dropout_prob": ("--dropout-prob", args.dropout_prob),
        "gps_outlier_prob": ("--outlier-prob", args.outlier_prob),
    }
    changes = {name: value for name, (_, value) in overrides.items() if value is not None}
    try:
        return dataclasses.replace(base, **changes)
    except ProtocolError as exc:
        flag = overrides.get(exc.path, (exc.path, None))[0]
        raise ProtocolError(flag, exc.message) from None


class BusSink:
    """`Sink` over a `protocol.links.bus.Bus`: every put is a publish."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus

    def put(self, key: str, payload: bytes) -> None:
        self.bus.publish(key, payload)


def _check_run_args(args: argparse.Namespace) -> None:
    if not (args.speedup > 0 and args.speedup < float("inf")):
        raise ProtocolError("--speedup", f"must be a finite number > 0, got {args.speedup:g}")
    if args.duration is not None and not args.duration >= 0:
        raise ProtocolError("--duration", f"must be >= 0, got {args.duration:g}")
    if not args.summary_s > 0:
        raise ProtocolError("--summary-s", f"must be > 0, got {args.summary_s:g}")
    if args.truth_rate_hz is not None and not (0 < args.truth_rate_hz < float("inf")):
        raise ProtocolError("--truth-rate-hz", f"must be a finite number > 0, got "
                            f"{args.truth_rate_hz:g}")


def serve(publisher, stop: threading.Event, *, speedup: float = 1.0,
          duration_s: float | None = None, summary_s: float = 10.0,
          clock: Callable[[], float] = time.monotonic) -> None:
    """Run ``publisher`` on absolute deadlines until ``stop`` is set or the duration ends."""
    t0 = clock()
    next_summary = t0 + summary_s
    worst_late_s = 0.0
    while not stop.is_set():
        t_sim = publisher.next_event_s()
        if duration_s is not None and t_sim > duration_s + 1e-9:
            break
        deadline = t0 + t_sim / speedup
        wait = deadline - clock()
        if wait > 0 and stop.wait(wait):
            break
        worst_late_s = max(worst_late_s, clock() - deadline)
        publisher.publish_until(t_sim)
        now = clock()
        if now >= next_summary:
            s = publisher.stats
            log.info("t=%.1f s: %d fixes (%d dropped, %d outliers), %d truth samples; "
                     "worst lateness %.1f ms", t_sim, s.fixes, s.dropouts, s.outliers, s.truths,
                     1e3 * worst_late_s)
            next_summary = now + summary_s
            worst_late_s = 0.0


def run(args: argparse.Namespace, stop: threading.Event | None = None) -> int:
    import numpy as np

    from protocol.scenario import load_scenario
    from sitl_sim.ground.publisher import GroundPublisher
    from sitl_sim.ground.traffic import Traffic

    _check_run_args(args)
    keys.check_name(args.fleet, "--fleet")
    stop = stop or threading.Event()
    scenario = load_scenario(args.scenario)
    traffic_params = traffic_from_args(scenario.traffic, args)
    conf = console.zenoh_from_args(args)
    t_build = time.perf_counter()
    traffic = Traffic.from_scenario(scenario, np.random.default_rng(args.seed),
                                    traffic=traffic_params)
    log.info("scenario %s: %d ground vehicles%s, built in %.2f s", scenario.source,
             len(traffic.ids),
             "" if traffic.graph is None else
             f" on {traffic.graph.total_length_m:.0f} m of road ({traffic.graph.n_edges} edges)",
             time.perf_counter() - t_build)
    bus = ZenohBus(conf)
    try:
        publisher = GroundPublisher(traffic, BusSink(bus), scenario.origin, fleet=args.fleet,
                                    truth_rate_hz=args.truth_rate_hz, epoch_unix_s=time.time())
        log.info("publishing fleet %r: GPS at %g Hz (sigma %g m, dropout %g, outliers %g), "
                 "truth at %g Hz, speedup %g, zenoh id %s", args.fleet, publisher.gps_rate_hz,
                 traffic_params.gps_noise_m, traffic_params.gps_dropout_prob,
                 traffic_params.gps_outlier_prob, publisher.truth_rate_hz, args.speedup,
                 bus.zid())
        serve(publisher, stop, speedup=args.speedup, duration_s=args.duration,
              summary_s=args.summary_s)
    finally:
        bus.close()
    s = publisher.stats
    log.info("stopped: %d fixes, %d truth samples published", s.fixes, s.truths)
    return 0


def main(argv: list[str] | None = None) -> int:
    return console.serve_main(build_parser(), run, argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
