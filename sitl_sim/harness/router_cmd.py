"""`relay-sim router`: a standalone Zenoh router, so a deployment needs no separate zenohd.

It opens one Zenoh session in router mode (eclipse-zenoh's own router, the same code as
`zenohd`) and keeps it open until SIGINT or SIGTERM. Endpoints come from the flags, or a
full Zenoh JSON5 configuration (for example a secured one with TLS, credentials and an
access-control list) from ``--config``; flags given with ``--config`` are inserted on top.
Multicast scouting is off unless the configuration file turns it on.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading

from protocol.errors import ProtocolError
from protocol.links.cli import add_subcommand, stop_on_signals

log = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_subcommand(sub, "router", "run a standalone Zenoh router (no zenohd needed)", __doc__)
    p.add_argument("--listen", action="append", default=[], metavar="EP",
                   help="endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable; "
                        "default tcp/127.0.0.1:7447 when no --config is given)")
    p.add_argument("--connect", action="append", default=[], metavar="EP",
                   help="another router to join, e.g. tcp/10.0.0.1:7447 (repeatable)")
    p.add_argument("--config", metavar="FILE",
                   help="a Zenoh JSON5 configuration file (mode is forced to router)")
    return p


def build_config(args: argparse.Namespace):
    from protocol.links.zenoh_config import check_endpoint, zenoh_config
    from sitl_sim.harness.router import LEASE_S

    listen = [check_endpoint(ep, "--listen") for ep in args.listen]
    connect = [check_endpoint(ep, "--connect") for ep in args.connect]
    if args.config is None:
        return zenoh_config(connect=connect, listen=listen or ["tcp/127.0.0.1:7447"],
                            mode="router", lease_s=LEASE_S, scouting="off", flag_prefix="--")
    return zenoh_config(args.config, connect, listen, mode="router", scouting="file",
                        flag_prefix="--")


def run(args: argparse.Namespace) -> int:
    import zenoh

    conf = build_config(args)
    stop = threading.Event()
    stop_on_signals(stop)  # a second signal forces the exit
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        raise ProtocolError("zenoh router", f"cannot start: {exc}") from None
    with session:
        print(f"relay-sim router: zenoh router {session.zid()} running; Ctrl-C stops it",
              file=sys.stderr, flush=True)
        while not stop.wait(0.2):
            pass
    print("relay-sim router: stopped", file=sys.stderr)
    return 0
