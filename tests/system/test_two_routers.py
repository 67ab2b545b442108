"""Scale-out: two Zenoh routers on different localhost ports, connected to each other,
with the companions split between them. Every child is a Zenoh client, which talks to
its own router only, so a plan that reaches a companion on the other router has crossed
the router-to-router link.
"""

import json

import pytest

from sitl_sim.harness.live_mission import LiveMission, RunConfig
from sitl_sim.harness.router import EmbeddedRouter
from sitl_sim.scenarios import DEFAULT_SCENARIO

pytestmark = pytest.mark.system

DURATION_S = 12.0


def test_companions_on_two_routers_see_each_other(tmp_path):
    with EmbeddedRouter() as r1, EmbeddedRouter(connect=[r1.endpoint]) as r2:
        assert r1.port != r2.port
        config = RunConfig(scenario_path=DEFAULT_SCENARIO, out_dir=tmp_path,
                           duration_s=DURATION_S, zenoh_routers=(r1.endpoint, r2.endpoint),
                           progress=False, plots=False)
        mission = LiveMission(config)
        result = mission.run()
        assert str(r2.session.zid()) in {str(z) for z in r1.session.info.routers_zid()}

    # Companions 1 and 3 were clients of router 1, companion 2 of router 2 only.
    cfgs = [json.loads((tmp_path / f"zenoh-client-{i}.json5").read_text()) for i in (0, 1)]
    assert [c["connect"]["endpoints"] for c in cfgs] == [[r1.endpoint], [r2.endpoint]]
    assert all(c["mode"] == "client" for c in cfgs)
    for uid, cfg in ((1, 0), (2, 1), (3, 0)):
        argv = mission.processes.get(f"companion-{uid}").spec.argv
        assert argv[argv.index("--zenoh-config") + 1] == str(tmp_path / f"zenoh-client-{cfg}.json5")

    ex = result.extras
    assert ex["embedded_router"] is False
    assert ex["zenoh_routers"] == [r1.endpoint, r2.endpoint]
    assert all(c == 0 for c in ex["exit_codes"].values()), ex["exit_codes"]
    # Every companion planned around both peers (its reports, over the bus), and its
    # reports crossed the routers too: the recorder is a client of router 1 only.
    diag = result.diagnostics
    assert {u: d.peers_seen for u, d in diag.items()} == {1: (2, 3), 2: (1, 3), 3: (1, 2)}
    assert {u: d.max_peers for u, d in diag.items()} == {1: 2, 2: 2, 3: 2}
    assert all(d.final and d.reports_missed == 0 for d in diag.values()), diag
    for uid, stats in result.command_stats().items():
        assert stats.commands_sent >= (DURATION_S - stats.first_s) / 0.5 - 2, uid
        assert stats.max_command_gap_s <= 0.75, uid
