"""The shipped secure Zenoh configuration (docs/zenoh/): mutual TLS and the fleet's ACL.

A real Zenoh router runs in this process from docs/zenoh/router.json5, with only its
listening port and certificate paths substituted; clients load the shipped client files
(uav-1.json5, ground-g1.json5, ground-sim.json5, observer.json5) the same way. The
certificates are made at test time (`tests.hardening.pki`). A legitimate subscriber,
configured as UAV 1's companion, counts what reaches it:

* positive controls: UAV 2's 1,000 plans, g1's and the simulator's 1,000 fixes and UAV 2's
  liveliness token all arrive, in order;
* a vehicle with valid credentials publishing under another's key (UAV 3 as UAV 2, g1
  as g2, g1 as a UAV), or declaring another UAV's token: 0 of 1,000 arrive;
* clients without valid credentials (no certificate, a certificate of another CA, plain
  TCP) cannot connect at all, and a certificate of the fleet's CA whose name is no
  subject (CN "intruder") connects but gets 0 of 1,000 through;
* payloads over 64 KiB are dropped by the router.
"""

from __future__ import annotations

import json
import re
import signal
import socket
import threading
import time
from pathlib import Path

import pytest
import zenoh

from protocol import keys
from protocol.messages import Plan, decode_as
from protocol.scenario import load_scenario
from tests.hardening.fuzz_inputs import good_plan
from tests.hardening.pki import make_pki
from tests.processes import Recorder, counters_of, free_port, start, stop

pytestmark = pytest.mark.timeout(300)

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "docs" / "zenoh"
N = 1000
NAMES = ["router", "uav-1", "uav-2", "uav-3", "ground-g1", "ground-sim", "observer",
         "intruder"]
BLOCK = zenoh.CongestionControl.BLOCK


class Fleet:
    """The router of docs/zenoh/router.json5 and clients of the shipped client files."""

    def __init__(self, pki: Path, rogue: Path) -> None:
        self.pki, self.rogue = pki, rogue
        self.port = free_port(socket.SOCK_STREAM)
        conf = zenoh.Config.from_file(str(CONFIGS / "router.json5"))
        conf.insert_json5("listen/endpoints", json.dumps([f"tls/127.0.0.1:{self.port}"]))
        for field, name in (("root_ca_certificate", "ca.pem"),
                            ("listen_certificate", "router.pem"),
                            ("listen_private_key", "router.key")):
            conf.insert_json5(f"transport/link/tls/{field}", json.dumps(str(pki / name)))
        self.router = zenoh.open(conf)

    def config(self, file: str, cn: str | None, *, pki: Path | None = None,
               endpoint: str | None = None) -> zenoh.Config:
        """``file`` of docs/zenoh with this router and ``cn``'s certificate (None: none)."""
        conf = zenoh.Config.from_file(str(CONFIGS / file))
        ep = endpoint or f"tls/localhost:{self.port}"
        conf.insert_json5("connect/endpoints", json.dumps([ep]))
        tls = "transport/link/tls"
        conf.insert_json5(f"{tls}/root_ca_certificate", json.dumps(str(self.pki / "ca.pem")))
        folder = pki or self.pki
        for field, suffix in (("connect_certificate", "pem"), ("connect_private_key", "key")):
            value = None if cn is None else str(folder / f"{cn}.{suffix}")
            conf.insert_json5(f"{tls}/{field}", json.dumps(value))
        if endpoint is not None and endpoint.startswith("tcp/"):
            conf.insert_json5("transport/link/protocols", json.dumps(["tcp"]))
        return conf

    def client(self, file: str, cn: str | None, **kw) -> zenoh.Session:
        return zenoh.open(self.config(file, cn, **kw))

    def close(self) -> None:
        self.router.close()


class Inbox:
    """UAV 1's view of the fleet: the keys a companion subscribes to, counted."""

    def __init__(self, session: zenoh.Session) -> None:
        self.lock = threading.Lock()
        self.samples: list[tuple[str, bytes]] = []
        self.tokens: list[tuple[str, bool]] = []
        f = "default"
        for ke in (keys.ground_gps_all(f), keys.uav_plan_all(f)):
            session.declare_subscriber(ke, self._on_sample)
        session.liveliness().declare_subscriber(keys.alive_uav_all(f), self._on_token,
                                                history=True)

    def _on_sample(self, sample) -> None:
        with self.lock:
            self.samples.append((str(sample.key_expr), sample.payload.to_bytes()))

    def _on_token(self, sample) -> None:
        with self.lock:
            self.tokens.append((str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    def tagged(self, tag: bytes) -> list[tuple[str, bytes]]:
        with self.lock:
            return [(k, p) for k, p in self.samples if p.startswith(tag)]

    def wait(self, tag: bytes, n: int, timeout_s: float = 20.0) -> list:
        deadline = time.monotonic() + timeout_s
        while len(self.tagged(tag)) < n and time.monotonic() < deadline:
            time.sleep(0.02)
        return self.tagged(tag)


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    base = tmp_path_factory.mktemp("pki")
    pki = make_pki(base / "fleet", NAMES)
    rogue = make_pki(base / "rogue", ["uav-2"], ca_name="rogue-ca")
    f = Fleet(pki, rogue)
    yield f
    f.close()


@pytest.fixture(scope="module")
def inbox(fleet):
    session = fleet.client("uav-1.json5", "uav-1")
    box = Inbox(session)
    time.sleep(0.5)
    yield box
    session.close()


def _publish(session: zenoh.Session, key: str, tag: bytes, n: int = N, *,
             expect_match: bool = True, size: int = 0) -> None:
    """``n`` puts of ``tag + index`` on ``key``; first waits for the router's routes."""
    pub = session.declare_publisher(key, congestion_control=BLOCK)
    deadline = time.monotonic() + (5.0 if expect_match else 1.0)
    while not pub.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.02)
    if expect_match:
        assert pub.matching_status.matching, f"no route for {key}"
    pad = b"x" * size
    for i in range(n):
        pub.put(tag + b"-%d-" % i + pad)
    pub.undeclare()


def test_legitimate_publishers_all_arrive_in_order(fleet, inbox, figures):
    uav2 = fleet.client("uav-1.json5", "uav-2")
    g1 = fleet.client("ground-g1.json5", "ground-g1")
    sim = fleet.client("ground-sim.json5", "ground-sim")
    observer = fleet.client("observer.json5", "observer")
    seen_by_observer: list = []
    observer.declare_subscriber("relay/v1/default/**",
                                lambda s: seen_by_observer.append(str(s.key_expr)))
    try:
        token = uav2.liveliness().declare_token(keys.alive_uav("default", 2))
        time.sleep(0.5)
        _publish(uav2, keys.uav_plan("default", 2), b"legit-plan")
        _publish(g1, keys.ground_gps("default", "g1"), b"legit-g1")
        _publish(sim, keys.ground_gps("default", "g2"), b"legit-sim")
        for tag, key in ((b"legit-plan", keys.uav_plan("default", 2)),
                         (b"legit-g1", keys.ground_gps("default", "g1")),
                         (b"legit-sim", keys.ground_gps("default", "g2"))):
            got = inbox.wait(tag, N)
            assert len(got) == N, (tag, len(got))
            assert {k for k, _ in got} == {key}
            assert [int(p.split(b"-")[2]) for _, p in got] == list(range(N))
        figures("zenoh_security.legitimate.sent_each", N)
        figures("zenoh_security.legitimate.received_min", min(
            len(inbox.tagged(tag)) for tag in (b"legit-plan", b"legit-g1", b"legit-sim")))
        token.undeclare()
        deadline = time.monotonic() + 5.0
        while (keys.alive_uav("default", 2), False) not in inbox.tokens \
                and time.monotonic() < deadline:
            time.sleep(0.02)
        assert (keys.alive_uav("default", 2), True) in inbox.tokens
        assert (keys.alive_uav("default", 2), False) in inbox.tokens
        assert seen_by_observer.count(keys.uav_plan("default", 2)) == N
    finally:
        for s in (uav2, g1, sim, observer):
            s.close()


def test_a_vehicle_cannot_publish_under_another_vehicles_key(fleet, inbox, figures):
    uav3 = fleet.client("uav-1.json5", "uav-3")
    g1 = fleet.client("ground-g1.json5", "ground-g1")
    uav2 = fleet.client("uav-1.json5", "uav-2")
    start = len(inbox.tokens)
    try:
        forged_token = uav3.liveliness().declare_token(keys.alive_uav("default", 2))
        # Each forger has a route (it learns where the subscribers are), so its puts do
        # leave it: the router is what drops them.
        _publish(uav3, keys.uav_plan("default", 2), b"forged-uav3-as-uav2")
        _publish(uav3, keys.ground_gps("default", "g1"), b"forged-uav3-as-g1")
        _publish(g1, keys.ground_gps("default", "g2"), b"forged-g1-as-g2")
        _publish(g1, keys.uav_plan("default", 2), b"forged-g1-as-uav2")
        # Positive controls on the same keys and credentials, sent after the forgeries.
        own_token = uav3.liveliness().declare_token(keys.alive_uav("default", 3))
        _publish(uav2, keys.uav_plan("default", 2), b"control-uav2")
        _publish(g1, keys.ground_gps("default", "g1"), b"control-g1")
        _publish(uav3, keys.uav_plan("default", 3), b"control-uav3")
        for tag in (b"control-uav2", b"control-g1", b"control-uav3"):
            assert len(inbox.wait(tag, N)) == N, tag
        time.sleep(0.5)
        assert inbox.tagged(b"forged") == []
        figures("zenoh_security.impersonation.sent_each", N)
        figures("zenoh_security.impersonation.forged_received", len(inbox.tagged(b"forged")))
        figures("zenoh_security.impersonation.controls_received_min", min(
            len(inbox.tagged(t)) for t in (b"control-uav2", b"control-g1", b"control-uav3")))
        forged_token.undeclare()
        own_token.undeclare()
        time.sleep(0.3)
        events = inbox.tokens[start:]
        assert (keys.alive_uav("default", 3), True) in events  # UAV 3's own: seen
        assert not any(k == keys.alive_uav("default", 2) for k, _ in events)  # forged: not
    finally:
        for s in (uav3, g1, uav2):
            s.close()


def test_clients_without_valid_credentials_get_nothing_through(fleet, inbox, figures):
    refused = {
        "no certificate": lambda: fleet.config("uav-1.json5", None),
        "certificate of another CA": lambda: fleet.config("uav-1.json5", "uav-2",
                                                          pki=fleet.rogue),
        "plain TCP": lambda: fleet.config("uav-1.json5", None,
                                          endpoint=f"tcp/127.0.0.1:{fleet.port}"),
    }
    n_refused = 0
    for what, conf in refused.items():
        with pytest.raises(zenoh.ZError):
            session = zenoh.open(conf())
            try:  # reached only if the router let it in: show what got through
                _publish(session, keys.uav_plan("default", 2), b"forged-" + what.encode(),
                         expect_match=False)
            finally:
                session.close()
        n_refused += 1
    # The fleet's CA, but a name that is no subject of the ACL: in, and denied everything.
    intruder = fleet.client("uav-1.json5", "intruder")
    uav2 = fleet.client("uav-1.json5", "uav-2")
    start = len(inbox.tokens)
    try:
        token = intruder.liveliness().declare_token(keys.alive_uav("default", 2))
        _publish(intruder, keys.uav_plan("default", 2), b"forged-intruder", expect_match=False)
        _publish(intruder, keys.ground_gps("default", "g1"), b"forged-intruder-gps",
                 expect_match=False)
        _publish(uav2, keys.uav_plan("default", 2), b"control-after-intruder")
        assert len(inbox.wait(b"control-after-intruder", N)) == N
        time.sleep(0.5)
        assert inbox.tagged(b"forged") == []
        token.undeclare()
        time.sleep(0.3)
        assert not any(k == keys.alive_uav("default", 2) for k, _ in inbox.tokens[start:])
        figures("zenoh_security.credentials.attempts", len(refused))
        figures("zenoh_security.credentials.refused", n_refused)
        figures("zenoh_security.credentials.intruder_sent", N)
        figures("zenoh_security.credentials.intruder_received",
                len(inbox.tagged(b"forged-intruder")))
    finally:
        intruder.close()
        uav2.close()


def test_payloads_over_64_kib_are_dropped_by_the_router(fleet, inbox, figures):
    uav2 = fleet.client("uav-1.json5", "uav-2")
    sent = {b"big": (50, 70_000), b"huge": (2, 10 * 2**20), b"small-after-big": (100, 60_000)}
    try:
        for tag, (n, size) in sent.items():
            _publish(uav2, keys.uav_plan("default", 2), tag, n, size=size)
        assert len(inbox.wait(b"small-after-big", 100)) == 100
        time.sleep(0.5)
        assert inbox.tagged(b"big") == [] and inbox.tagged(b"huge") == []
        for tag, name in ((b"big", "big"), (b"huge", "huge"), (b"small-after-big", "small")):
            n, size = sent[tag]
            figures(f"zenoh_security.oversize.{name}_sent", n)
            figures(f"zenoh_security.oversize.{name}_received", len(inbox.tagged(tag)))
        figures("zenoh_security.oversize.big_kb", sent[b"big"][1] // 1000)
        figures("zenoh_security.oversize.huge_mib", sent[b"huge"][1] // 2**20)
    finally:
        uav2.close()


# -- the daemons themselves through the secure router -------------------------------------
def _deployed(fleet: Fleet, file: str, folder: Path) -> Path:
    """The shipped client file with this router's address and the test's certificates."""
    text = (CONFIGS / file).read_text()
    text = text.replace("tls/relay-router:7447", f"tls/localhost:{fleet.port}")
    text = text.replace("/etc/relay/zenoh/", f"{fleet.pki}/")
    path = folder / file
    path.write_text(text)
    return path


@pytest.mark.system
def test_companion_and_ground_simulator_run_through_the_secure_router(fleet, tmp_path,
                                                                     figures):
    """relay-companion (uav-1.json5) and relay-ground (ground-sim.json5) work through the
    router; UAV 2's plans reach the companion, UAV 3's forgeries of them do not."""
    scenario_file = ROOT / "sitl_sim" / "scenarios" / "default.json"
    mav_port = free_port(socket.SOCK_DGRAM)
    comp_log = tmp_path / "companion.log"
    observer = fleet.client("observer.json5", "observer")
    uav2 = fleet.client("uav-1.json5", "uav-2")
    uav3 = fleet.client("uav-1.json5", "uav-3")
    plans, alive, fixes = Recorder(), Recorder(), Recorder()
    observer.declare_subscriber(keys.uav_plan("default", 1), plans)
    observer.declare_subscriber(keys.ground_gps_all("default"), fixes)
    observer.liveliness().declare_subscriber(keys.alive_uav_all("default"), alive,
                                             history=True)
    procs = []
    sent = 0
    try:
        procs.append(start(["sitl_sim.autopilot.cli", "--scenario", str(scenario_file),
                            "--uav-id", "1", "--link", f"udpout:127.0.0.1:{mav_port}"],
                           tmp_path / "sitl.log"))
        procs.append(start(["sitl_sim.ground.cli", "--scenario", str(scenario_file),
                            "--zenoh-config", str(_deployed(fleet, "ground-sim.json5",
                                                            tmp_path))],
                           tmp_path / "ground.log"))
        comp = start(["companion.daemon.cli", "--scenario", str(scenario_file), "--uav-id",
                      "1", "--mavlink", f"udpin:127.0.0.1:{mav_port}", "--zenoh-config",
                      str(_deployed(fleet, "uav-1.json5", tmp_path))], comp_log)
        procs.append(comp)
        deadline = time.monotonic() + 240.0
        while not plans.snapshot():
            assert comp.poll() is None and time.monotonic() < deadline, \
                comp_log.read_text()[-3000:]
            time.sleep(0.1)
        token = uav2.liveliness().declare_token(keys.alive_uav("default", 2))
        legit = uav2.declare_publisher(keys.uav_plan("default", 2), congestion_control=BLOCK)
        forged = uav3.declare_publisher(keys.uav_plan("default", 2), congestion_control=BLOCK)
        start_m = next(u.position_m for u in load_scenario(scenario_file).uavs if u.id == 2)
        t_end = time.time() + 8.0
        k = 0
        while time.time() < t_end:
            now = time.time()
            legit.put(good_plan("default", 2, start_m, now, k)[1])
            sent += 1
            # A forgery with a newer sequence number: it would displace UAV 2's plans.
            forged.put(good_plan("default", 2, (0.0, 0.0, 100.0), now, 10_000 + k)[1])
            k += 1
            time.sleep(0.5)
        time.sleep(1.0)
        comp.send_signal(signal.SIGINT)
        assert comp.wait(timeout=15) == 0, comp_log.read_text()[-3000:]
        token.undeclare()
    finally:
        for proc in procs:
            stop(proc)
        for s in (observer, uav2, uav3):
            s.close()
    c = counters_of(comp_log)
    assert c.get("plans_used", 0) == sent, c
    assert c.get("plans_received", 0) - c.get("plans_own", 0) == sent, c
    assert c.get("fixes_accepted", 0) > 0 and c.get("fixes_invalid", 0) == 0, c
    assert fixes.snapshot(), "the observer saw no ground fixes"
    assert " tracks 12, peers 1," in comp_log.read_text()
    assert any(k == keys.alive_uav("default", 1) for _, k, _, _ in alive.snapshot())
    assert all(decode_as(Plan, p).uav_id == 1 for _, _, _, p in plans.snapshot())
    tracks = re.findall(r" tracks (\d+), peers", comp_log.read_text())
    figures("zenoh_security.daemons.plans_sent", sent)
    figures("zenoh_security.daemons.plans_used", c.get("plans_used", 0))
    figures("zenoh_security.daemons.forged_received",
            c.get("plans_received", 0) - c.get("plans_own", 0) - sent)
    figures("zenoh_security.daemons.ground_tracks", max(int(t) for t in tracks))
