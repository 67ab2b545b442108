"""The console scripts' shared shell (`protocol.links.cli`): the one-line parser, the shared
options, the exit-2 line and the stop signals, and that every console script is built on it."""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import os
import signal
import threading

import pytest

from protocol.errors import ProtocolError
from protocol.links import cli as console

SCRIPTS = ("companion.daemon.cli", "sitl_sim.autopilot.cli", "sitl_sim.ground.cli",
           "sitl_sim.ground.gps_bridge_cli", "sitl_sim.ground.mavlink_bridge_cli",
           "sitl_sim.harness.cli")


def _parser() -> console.Parser:
    p = console.Parser(prog="prog")
    p.add_argument("--seed", type=console.int_in(0))
    p.add_argument("--uav-id", type=console.mavlink_id)
    return p


def test_a_bad_flag_is_one_line_and_exit_2(capsys):
    with pytest.raises(SystemExit) as info:
        _parser().parse_args(["--see", "1"])  # an abbreviation of --seed is not taken
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err == "prog: error: unrecognized arguments: --see 1 (see --help)\n"


@pytest.mark.parametrize("argv, message", [
    (["--seed", "x"], "argument --seed: expected an integer, got 'x'"),
    (["--seed", "-1"], "argument --seed: must be >= 0, got -1"),
    (["--uav-id", "0"], "argument --uav-id: must be in 1..255 (the MAVLink system id), got 0"),
    (["--uav-id", "256"], "argument --uav-id: must be in 1..255 (the MAVLink system id), "
                          "got 256"),
])
def test_integers_out_of_range_name_the_range(argv, message, capsys):
    with pytest.raises(SystemExit):
        _parser().parse_args(argv)
    assert capsys.readouterr().err == f"prog: error: {message} (see --help)\n"
    assert console.int_in(1, 255)("255") == 255 and console.int_in(0)("0") == 0


def test_subcommands_report_the_same_way(capsys):
    p = console.Parser(prog="top", formatter_class=argparse.HelpFormatter)
    sub = p.add_subparsers(dest="command")
    s = console.add_subcommand(sub, "go", "go somewhere", "Go.\n\n    laid out as written")
    s.add_argument("--far", type=console.int_in(1))
    assert isinstance(s, console.Parser) and s.allow_abbrev is False
    assert "    laid out as written" in s.format_help()
    with pytest.raises(SystemExit) as info:
        p.parse_args(["go", "--far", "0"])
    assert info.value.code == 2
    assert capsys.readouterr().err == \
        "top go: error: argument --far: must be >= 1, got 0 (see --help)\n"
    with pytest.raises(SystemExit) as info:  # what no parser takes, the top one reports
        p.parse_args(["go", "--fa", "1"])
    assert info.value.code == 2
    assert capsys.readouterr().err == "top: error: unrecognized arguments: --fa 1 (see --help)\n"


def test_run_main_turns_bad_input_into_one_line_and_exit_2(capsys):
    def bad(flag: str) -> int:
        raise ProtocolError(flag, "must be > 0, got 0")

    assert console.run_main("prog", bad, "--rate-hz") == 2
    assert capsys.readouterr().err == "prog: error: --rate-hz: must be > 0, got 0\n"
    assert console.run_main("prog", lambda a, b: a + b, 1, 2) == 3
    with pytest.raises(ZeroDivisionError):  # a bug is not bad input: it is not swallowed
        console.run_main("prog", lambda: 1 // 0)


@pytest.mark.parametrize("quiet, argv, level", [
    (False, [], logging.WARNING), (False, ["-v"], logging.INFO), (False, ["-vv"], logging.DEBUG),
    (True, [], logging.INFO), (True, ["-v"], logging.DEBUG), (True, ["-q"], logging.WARNING),
])
def test_verbosity(quiet, argv, level):
    p = console.Parser(prog="prog")
    console.add_verbosity(p, quiet=quiet)
    assert console.log_level(p.parse_args(argv)) == level


def test_the_zenoh_options_make_the_session_config(tmp_path):
    p = console.Parser(prog="prog")
    console.add_fleet(p)
    console.add_zenoh_options(p)
    args = p.parse_args([])
    assert args.fleet == "default"
    assert (args.zenoh_connect, args.zenoh_listen, args.zenoh_mode, args.zenoh_config) == \
        (None, None, None, None)
    f = tmp_path / "z.json5"
    f.write_text("{ }")
    args = p.parse_args(["--zenoh-connect", "tcp/127.0.0.1:7447", "--zenoh-mode", "client",
                         "--zenoh-config", str(f)])
    conf = console.zenoh_from_args(args)
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    with pytest.raises(ProtocolError) as info:
        console.zenoh_from_args(p.parse_args(["--zenoh-listen", "nowhere"]))
    assert info.value.path == "--zenoh-listen"
    no_mode = console.Parser(prog="prog")
    console.add_zenoh_options(no_mode, mode=False)
    assert "--zenoh-mode" not in no_mode.format_help()


def test_a_second_signal_exits_at_once():
    stop = threading.Event()
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        console.stop_on_signals(stop)
        os.kill(os.getpid(), signal.SIGTERM)  # delivered before kill returns (main thread)
        assert stop.is_set()
        with pytest.raises(SystemExit) as info:
            os.kill(os.getpid(), signal.SIGINT)
        assert info.value.code == 130
    finally:
        for s, handler in before.items():
            signal.signal(s, handler)


@pytest.mark.parametrize("module", SCRIPTS)
def test_every_console_script_is_built_on_the_shared_parser(module):
    parser = importlib.import_module(module).build_parser()
    assert isinstance(parser, console.Parser) and parser.allow_abbrev is False
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    for action in subs:  # relay-sim's subcommands
        for name, sub in action.choices.items():
            assert isinstance(sub, console.Parser) and sub.allow_abbrev is False, name


def test_relay_sim_builds_only_the_subcommand_it_is_given():
    cli = importlib.import_module("sitl_sim.harness.cli")
    every = cli.build_parser()
    (action,) = [a for a in every._actions if isinstance(a, argparse._SubParsersAction)]
    # The name table matches what each module registers, in --help's order.
    assert list(action.choices) == [name for name, _ in cli.SUBCOMMANDS]
    for name, _ in cli.SUBCOMMANDS:
        one = cli.build_parser(name)
        (sub,) = [a for a in one._actions if isinstance(a, argparse._SubParsersAction)]
        assert list(sub.choices) == [name]
    assert cli._command_of(["-v", "fast", "--duration", "5"]) == "fast"
    assert cli._command_of(["--help"]) is None and cli._command_of(["nope"]) is None
