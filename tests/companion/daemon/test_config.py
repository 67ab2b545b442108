"""Companion configuration: defaults, TOML, CLI over TOML, errors that name the value."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.core import CorePolicy
from companion.daemon import cli
from companion.daemon.config import (
    ConfigError,
    DaemonConfig,
    build_config,
    default_mavlink_url,
    load_toml,
)
from companion.tracking.tracker import TrackerParams

EXAMPLE = Path(__file__).resolve().parents[3] / "companion" / "daemon" / "example.toml"


def parse(argv):
    return cli.config_from_args(cli.build_parser().parse_args(argv))


def test_defaults_follow_the_uav_id():
    c = DaemonConfig.flat(scenario=Path("s.json"), uav_id=3)
    assert c.mavlink_url == "udpin:127.0.0.1:14542" == default_mavlink_url(3)
    p = c.policy
    assert p.rng_seed == 3
    assert DaemonConfig.flat(scenario=Path("s"), uav_id=3, seed=11).policy.rng_seed == 11
    assert (p.planner, p.autopilot, p.style, p.fleet) == ("ga", "ardupilot", "bank", "default")
    assert p.guided_mode == 15 and p.source_component == 191 and p.fence_upload
    px4 = DaemonConfig.flat(scenario=Path("s.json"), uav_id=3, autopilot="px4").policy
    assert (px4.style, px4.guided_mode, px4.setpoint_rate_hz) == ("attitude", 393216, 20.0)


def test_example_toml_loads_and_documents_every_key():
    values = load_toml(EXAMPLE)
    c = build_config(values, {"scenario": "s.json", "uav_id": 1}, file_name=str(EXAMPLE))
    text = EXAMPLE.read_text()
    for name in [*DaemonConfig.__dataclass_fields__, *CorePolicy.__dataclass_fields__]:
        if name not in ("scenario", "uav_id", "tracker", "policy"):
            assert f"{name} =" in text, name
    assert "[tracker]" in text
    assert c.policy.peer_timeout_s == 2.0 and c.policy.tracker == TrackerParams()


def test_toml_values_paths_and_tracker_table(tmp_path):
    (tmp_path / "sub").mkdir()
    f = tmp_path / "sub" / "c.toml"
    f.write_text('scenario = "../scen.json"\nuav_id = 2\nplanner = "exhaustive"\n'
                 'zenoh_connect = ["tcp/10.0.0.1:7447"]\npeer_timeout_s = 4\n'
                 'zenoh_config = "/etc/z.json5"\n[tracker]\ngate_prob = 0.95\n'
                 'motion_model = "singer"\n')
    c = build_config(load_toml(f), file_name=str(f))
    assert c.scenario == tmp_path / "sub" / ".." / "scen.json"
    assert c.zenoh_config == Path("/etc/z.json5")
    assert (c.uav_id, c.policy.planner, c.policy.peer_timeout_s) == (2, "exhaustive", 4)
    assert c.zenoh_connect == ("tcp/10.0.0.1:7447",)
    assert c.policy.tracker == TrackerParams(gate_prob=0.95, motion_model="singer")


def test_cli_overrides_toml(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('scenario = "a.json"\nuav_id = 2\nplanner = "exhaustive"\nfleet = "blue"\n'
                 'autopilot = "px4"\ncommand_style = "body_rate"\nseed = 5\n'
                 'mavlink = "udpin:0.0.0.0:15000"\n'
                 'zenoh_listen = ["tcp/0.0.0.0:7447"]\n')
    c = parse(["--config", str(f)])
    p = c.policy
    assert (p.planner, p.fleet, p.seed, c.uav_id) == ("exhaustive", "blue", 5, 2)
    assert (c.policy.autopilot, c.policy.style, c.policy.fence_upload) == ("px4", "body_rate", True)
    c = parse(["--config", str(f), "--planner", "random", "--uav-id", "4", "--seed", "9",
               "--scenario", "b.json", "--autopilot", "ardupilot", "--command-style", "bank",
               "--no-fence-upload", "--mavlink",
               "udpout:127.0.0.1:16000", "--zenoh-listen", "tcp/127.0.0.1:7448", "-v"])
    p = c.policy
    assert (p.planner, c.uav_id, p.seed, p.command_style) == ("random", 4, 9, "bank")
    assert c.policy.autopilot == "ardupilot" and not c.policy.fence_upload
    assert c.scenario == Path("b.json") and c.mavlink == "udpout:127.0.0.1:16000"
    assert c.zenoh_listen == ("tcp/127.0.0.1:7448",) and c.log_level == "DEBUG"
    assert c.policy.fleet == "blue"  # no flag: the file's value stays


@settings(max_examples=30, deadline=None)
@given(st.sampled_from(["ga", "exhaustive", "random", "loiter", "none"]),
       st.one_of(st.none(), st.sampled_from(["ga", "exhaustive", "random", "loiter", "none"])),
       st.floats(0.01, 100.0), st.integers(1, 255))
def test_the_flag_wins_whenever_given(file_planner, flag_planner, timeout, uav):
    values = {"scenario": Path("s.json"), "uav_id": uav, "planner": file_planner,
              "peer_timeout_s": timeout}
    c = build_config(values, {"planner": flag_planner}, file_name="c.toml")
    assert c.policy.planner == (flag_planner or file_planner)
    assert c.policy.peer_timeout_s == timeout and c.uav_id == uav


@pytest.mark.parametrize("text, where", [
    ("peer_timeout_s = -1", "c.toml: peer_timeout_s"),
    ('peer_timeout_s = "2"', "c.toml: peer_timeout_s"),
    ("planning_fraction = 1.5", "c.toml: planning_fraction"),
    ('planner = "magic"', "c.toml: planner"),
    ('command_style = "roll"', "c.toml: command_style"),
    ("uav_id = 0", "c.toml: uav_id"),
    ("uav_id = 1.5", "c.toml: uav_id"),
    ('fleet = "a/b"', "c.toml: fleet"),
    ('autopilot = "inav"', "c.toml: autopilot"),
    ('command_style = "body_rate"', "c.toml: command_style"),  # ArduPlane: wings level
    ('autopilot = "px4"\ncommand_style = "bank"', "c.toml: command_style"),
    ("setpoint_rate_hz = 5", "c.toml: setpoint_rate_hz"),
    ("guided_timeout_s = 0", "c.toml: guided_timeout_s"),
    ('fence_upload = "no"', "c.toml: fence_upload"),
    ("zenoh_connect = [1]", "c.toml: zenoh_connect"),
    ('log_level = "LOUD"', "c.toml: log_level"),
    ("heartbeat_timeout_s = nan", "c.toml: heartbeat_timeout_s"),
    ("input_budget_fraction = 1.0", "c.toml: input_budget_fraction"),
    ("input_budget_fraction = 0", "c.toml: input_budget_fraction"),
    ("input_max_per_period = 0", "c.toml: input_max_per_period"),
    ("input_max_per_period = 2.5", "c.toml: input_max_per_period"),
])
def test_bad_toml_values_are_named(tmp_path, text, where):
    f = tmp_path / "c.toml"
    f.write_text(f'scenario = "s.json"\n{"" if "uav_id" in text else "uav_id = 1"}\n{text}\n')
    with pytest.raises(ConfigError) as info:
        build_config(load_toml(f), file_name="c.toml")
    assert info.value.path == where


@pytest.mark.parametrize("text, where, what", [
    ("speed = 3", "speed", "unknown key"),
    ("[tracker]\ngate_prob = 2.0", "tracker.gate_prob", "probability"),
    ("[tracker]\nfoo = 1", "tracker.foo", "unknown field"),
    ("peer_timeout_s = [1]", "peer_timeout_s", "single value"),
    ("scenario = 3", "scenario", "file path"),
    ("uav_id = ", "", "invalid TOML"),
])
def test_bad_toml_files_are_named(tmp_path, text, where, what):
    f = tmp_path / "c.toml"
    f.write_text(text + "\n")
    with pytest.raises(ConfigError) as info:
        load_toml(f)
    assert info.value.path == (f"{f}: {where}" if where else str(f))
    assert what in info.value.message
    with pytest.raises(ConfigError, match="cannot read"):
        load_toml(tmp_path / "missing.toml")


def test_cli_values_are_named_by_their_flag():
    with pytest.raises(ConfigError) as info:
        build_config({}, {"scenario": Path("s.json"), "uav_id": 1, "fleet": "a*b"})
    assert info.value.path == "--fleet"
    with pytest.raises(ConfigError) as info:
        build_config({}, {"uav_id": 1})
    assert info.value.path == "--scenario" and "required" in info.value.message


def _main(argv, capsys):
    code = cli.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    return code, err


def test_bad_flags_and_urls_exit_2_with_one_line(tmp_path, capsys):
    scen = tmp_path / "s.json"
    scen.write_text("{}")
    cases = [
        (["--scenario", str(scen)], "--uav-id"),  # no uav id: required
        (["--scenario", str(scen), "--uav-id", "1", "--mavlink", "bogus:thing"], "--mavlink"),
        (["--scenario", str(scen), "--uav-id", "1", "--mavlink", "udpin:127.0.0.1:99999"],
         "--mavlink"),
        (["--scenario", str(scen), "--uav-id", "1", "--zenoh-config",
          str(tmp_path / "none.json5")], "--zenoh-config"),
        (["--scenario", str(scen), "--uav-id", "1", "--config", str(tmp_path / "no.toml")],
         "--config"),
        (["--scenario", str(scen), "--uav-id", "1"], "version"),  # the scenario is empty
        (["--scenario", str(tmp_path / "gone.json"), "--uav-id", "1"], "gone.json"),
        # a style that does not fly the autopilot: ArduPlane reads body rates as level
        (["--scenario", str(scen), "--uav-id", "1", "--command-style", "body_rate"],
         "--command-style"),
        (["--scenario", str(scen), "--uav-id", "1", "--autopilot", "px4", "--command-style",
          "bank"], "--command-style"),
    ]
    for argv, needle in cases:
        code, err = _main(argv, capsys)
        assert code == 2, argv
        assert len(err) == 1 and err[0].startswith("relay-companion: error:"), err
        assert needle in err[0], (needle, err)
    for argv in (["--uav-id", "0"], ["--planner", "magic"], ["--seed", "x"]):
        with pytest.raises(SystemExit) as info:
            cli.build_parser().parse_args(argv)
        assert info.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "relay-companion: error:" in err[0]


def test_an_unknown_uav_id_is_named(tmp_path, capsys):
    from tests.companion.daemon.fakes import write_scenario

    scen = write_scenario(tmp_path)
    code, err = _main(["--scenario", str(scen), "--uav-id", "9"], capsys)
    assert code == 2 and len(err) == 1 and "--uav-id" in err[0] and "9" in err[0]
