"""`relay-sim router`: a standalone Zenoh router, so a deployment needs no separate zenohd.

It opens one Zenoh session in router mode (eclipse-zenoh's own router, the same code as
`zenohd`) and keeps it open until SIGINT or SIGTERM. Endpoints come from the flags, or a
full Zenoh JSON5 configuration (for example a secured one with TLS, credentials and an
access-control list) from ``--config``; flags given with ``--config`` are inserted on top.
Multicast scouting is off unless the configuration file turns it on.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading

from protocol.errors import ProtocolError

log = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "router",
        help="run a standalone Zenoh router (no zenohd needed)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--listen", action="append", default=[], metavar="EP",
                   help="endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable; "
                        "default tcp/127.0.0.1:7447 when no --config is given)")
    p.add_argument("--connect", action="append", default=[], metavar="EP",
                   help="another router to join, e.g. tcp/10.0.0.1:7447 (repeatable)")
    p.add_argument("--config", metavar="FILE",
                   help="a Zenoh JSON5 configuration file (mode is forced to router)")
    return p


def build_config(args: argparse.Namespace):
    import zenoh

    from sitl_sim.harness.router import check_endpoint, session_config

    listen = [check_endpoint(ep, "--listen") for ep in args.listen]
    connect = [check_endpoint(ep, "--connect") for ep in args.connect]
    if args.config is None:
        return session_config("router", listen=listen or ["tcp/127.0.0.1:7447"],
                              connect=connect)
    try:
        conf = zenoh.Config.from_file(args.config)
    except Exception as exc:  # zenoh raises its own error type with the parse message
        raise ProtocolError("--config", f"cannot load Zenoh config {args.config!r}: "
                                        f"{exc}") from None
    conf.insert_json5("mode", json.dumps("router"))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    return conf


def run(args: argparse.Namespace) -> int:
    import zenoh

    conf = build_config(args)
    stop = threading.Event()

    def on_signal(signum, _frame) -> None:
        if stop.is_set():  # a second signal forces the exit
            sys.exit(130)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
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
