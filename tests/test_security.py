"""The secure bus over TLS on loopback: a real router process with the bundle `teleop certs` writes.

- Without the right certificate *and* password nobody gets a session.
- Access control, deny by default: each role's publications reach the rig only on the keys of its
  table (shared/runtime/security.py); with access control switched off the same probe sees every one, so the
  probe can tell the difference.
- The live rig over TLS: a client authenticated as the dashboard publishes on channel/to_slave; the
  slave never uses those packets (its rx_seq never shows them, its position tracks the master's as
  in a clean run), and the rig still works.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from teleop.shared.core.messages import topics
from teleop.shared.runtime.ports import free_port
from teleop.shared.runtime.security import ROLES, Bundle, rights, write_bundle
from teleop.shared.runtime.session import BusSettings, make_config
from tests.netns_util import router_argv, stop, wait_port

pytestmark = pytest.mark.live
RIG = "demo"


def _config(bundle: Bundle | None, role: str | None, endpoint: str, timeout_ms: int = 5000, **tls: Any) -> zenoh.Config:
    """A client config as a component builds it (teleop.shared.runtime.session.make_config over the role's file)."""
    args = argparse.Namespace(
        mode="client",
        connect=[endpoint],
        listen=[],
        rig=RIG,
        zenoh_config=str(bundle.client_configs[role]) if bundle and role else None,
    )
    conf = make_config(BusSettings.of(args))
    conf.insert_json5("connect/timeout_ms", str(timeout_ms))
    for key, value in tls.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def _session(bundle: Bundle | None, role: str | None, endpoint: str, **tls: Any) -> zenoh.Session:
    return zenoh.open(_config(bundle, role, endpoint, **tls))


class Router:
    def __init__(self, config: Path, port: int) -> None:
        self.port = port
        self.endpoint = f"tls/127.0.0.1:{port}"
        self.proc = subprocess.Popen(router_argv(config), start_new_session=True, stdout=subprocess.DEVNULL)
        if not wait_port("127.0.0.1", port):
            stop(self.proc)
            raise RuntimeError(f"router on {port} did not come up")

    def close(self) -> int | None:
        return stop(self.proc)


def _bundle(tmp: Path, port: int, acl: bool = True) -> Bundle:
    b = write_bundle(tmp, listen=[f"tls/127.0.0.1:{port}"], server_names=("localhost", "127.0.0.1"))
    if not acl:
        conf = json.loads(b.router_config.read_text())
        conf["access_control"]["enabled"] = False
        b.router_config.write_text(json.dumps(conf))
    return b


@pytest.fixture(scope="module")
def secure(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Bundle, Router]]:
    port = free_port()
    b = _bundle(tmp_path_factory.mktemp("certs"), port)
    r = Router(b.router_config, port)
    try:
        yield b, r
    finally:
        assert r.close() == 0


# --- who gets a session ---------------------------------------------------------------------------


def _refused(bundle: Bundle | None, role: str | None, endpoint: str, **tls: Any) -> bool:
    """A refused client retries until its connect timeout: keep that short (the router answers at once)."""
    conf = _config(bundle, role, endpoint, timeout_ms=1000, **tls)  # a bad config must fail the test
    try:
        s = zenoh.open(conf)
    except zenoh.ZError:
        return True
    s.close()
    return False


def test_client_without_credentials_is_refused(secure: tuple[Bundle, Router], tmp_path: Path) -> None:
    b, r = secure
    ca = {"transport/link/tls/root_ca_certificate": str(b.out_dir / "ca.pem")}
    # plain TCP to the TLS port; TLS that trusts the CA but shows no certificate and no password
    assert _refused(None, None, f"tcp/127.0.0.1:{r.port}")
    assert _refused(None, None, r.endpoint, **ca)
    # a valid certificate with a wrong password; the right password without the certificate
    assert _refused(b, "dashboard", r.endpoint, **{"transport/auth/usrpwd/password": "guess"})
    no_cert = {"transport/link/tls/connect_certificate": None, "transport/link/tls/connect_private_key": None}
    assert _refused(b, "dashboard", r.endpoint, **no_cert)
    # a certificate and password from another CA (someone else's `teleop certs`)
    other = write_bundle(tmp_path / "other", listen=[r.endpoint], server_names=("127.0.0.1",))
    assert _refused(other, "channel", r.endpoint)
    # and the real thing gets in
    assert not _refused(b, "recorder", r.endpoint)


# --- what each role may publish -------------------------------------------------------------------


def _probe(b: Bundle, endpoint: str) -> set[tuple[str, str]]:
    """Every role puts on every contract key; returns the (key name, role) pairs a reader received."""
    names = [*topics(RIG), "recorder/status"]  # every key of docs/contract.md
    got: set[tuple[str, str]] = set()
    sessions: dict[str, zenoh.Session] = {}
    reader = _session(b, "recorder", endpoint)
    try:
        sub = reader.declare_subscriber(
            f"teleop/{RIG}/**", lambda s: got.add((str(s.key_expr).split("/", 2)[2], s.payload.to_string()))
        )
        pubs: dict[tuple[str, str], zenoh.Publisher] = {}
        for role in ROLES:
            sessions[role] = _session(b, role, endpoint)
            # declared publishers, as the components use (their writer-side filtering must see the reader)
            for name in names:
                pubs[role, name] = sessions[role].declare_publisher(f"teleop/{RIG}/{name}")
        time.sleep(1.0)  # let the router propagate the subscriber to every client
        for _round in range(3):
            for (role, _name), pub in pubs.items():
                pub.put(role)
            time.sleep(0.3)
        time.sleep(0.5)
        sub.undeclare()
    finally:
        for s in sessions.values():
            s.close()
        reader.close()
    return got


def test_access_control_allows_only_each_roles_keys(secure: tuple[Bundle, Router]) -> None:
    b, r = secure
    got = _probe(b, r.endpoint)
    want = {
        (name, role) for role in ROLES for name in [*topics(RIG), "recorder/status"] if name in rights(role).publish
    }
    assert got == want
    # the spec's lines, spelled out
    assert {role for name, role in got if name in ("channel/to_slave", "channel/to_master")} == {"channel"}
    assert {role for name, role in got if name in ("master/wave", "master/state")} == {"master"}
    assert {role for name, role in got if name in ("slave/wave", "slave/state")} == {"slave"}
    assert {name for name, role in got if role == "dashboard"} == {"channel/set", "operator"}
    assert {name for name, role in got if role == "recorder"} == {"recorder/status", "events"}  # contract.md


def test_probe_sees_everything_without_access_control(tmp_path: Path) -> None:
    port = free_port()
    b = _bundle(tmp_path, port, acl=False)
    r = Router(b.router_config, port)
    try:
        got = _probe(b, r.endpoint)
    finally:
        assert r.close() == 0
    assert got == {(name, role) for role in ROLES for name in [*topics(RIG), "recorder/status"]}


def test_mixed_credentials_can_do_nothing(secure: tuple[Bundle, Router], tmp_path: Path) -> None:
    """The dashboard's password with the relay's certificate: a session, but no subject matches it."""
    b, r = secure
    got: list[str] = []
    reader = _session(b, "recorder", r.endpoint)
    chimera = _session(
        b,
        "dashboard",
        r.endpoint,
        **{
            "transport/link/tls/connect_certificate": str(b.out_dir / "channel.pem"),
            "transport/link/tls/connect_private_key": str(b.out_dir / "channel.key"),
        },
    )
    try:
        reader.declare_subscriber(f"teleop/{RIG}/**", lambda s: got.append(str(s.key_expr)))
        time.sleep(0.8)
        for _ in range(5):
            chimera.put(f"teleop/{RIG}/channel/to_slave", b"x")
            chimera.put(f"teleop/{RIG}/operator", b"x")
            time.sleep(0.05)
        time.sleep(0.5)
    finally:
        chimera.close()
        reader.close()
    assert got == []


# --- the live rig over TLS, with an intruder --------------------------------------------------------

TELEOP = str(Path(sys.executable).parent / "teleop")
RATE_HZ = 500  # this test is about who may talk to whom; a 500 Hz rig holds on a loaded 2-core host
DT = 1.0 / RATE_HZ
AHEAD = 3  # the intruder's packets claim the tick 3 ahead, so the slave would use them first
OFFSET = 0.4 * DT  # ...and carry t = seq·dt + 0.4·dt (inside the slave's ±dt/2 check): a fingerprint
ATTACK_WAVE = 30.0  # a wave that would throw the 1 kg slave metres away in a second


def _intrude(b: Bundle, endpoint: str, until: Any) -> dict[int, float]:
    """Authenticated as the dashboard, read the slave's ticks and publish wave packets on
    channel/to_slave that the slave would accept and prefer; returns {seq: t} of what was sent."""
    sent: dict[int, float] = {}
    s = _session(b, "dashboard", endpoint)
    try:
        ring = s.declare_subscriber(f"teleop/{RIG}/slave/state", zenoh.handlers.RingChannel(4))
        pub = s.declare_publisher(f"teleop/{RIG}/channel/to_slave", express=True)
        while not until():
            newest = None
            while (sample := ring.try_recv()) is not None:
                newest = sample
            if newest is not None:
                k = json.loads(newest.payload.to_bytes())["seq"]
                if k * DT > 1.0 and (k + AHEAD) not in sent:  # from rig time 1 s on
                    seq = k + AHEAD
                    sent[seq] = seq * DT + OFFSET
                    pub.put(json.dumps({"seq": seq, "t": sent[seq], "wave": [ATTACK_WAVE]}))
            time.sleep(DT / 4)
    finally:
        s.close()
    return sent


def _exit_summary(text: str) -> dict[str, Any]:
    found = re.findall(r"stopped: (\{.*\})", text)
    assert found, text[-1500:]
    out: dict[str, Any] = json.loads(found[-1])
    return out


def _attacked_rig(tmp: Path, acl: bool, duration_s: float) -> tuple[list[dict[str, Any]], dict[int, float], Any]:
    """The whole rig over TLS (router, recorder, relay, slave, master as processes, each with its own
    credentials), attacked from t = 1 s. Returns the slave's logged states, what the intruder sent, and
    the slave's exit summary."""
    from teleop.shared.log.mcaplog import read_topics

    port = free_port()
    b = _bundle(tmp / "certs", port, acl=acl)
    r = Router(b.router_config, port)
    bus = ["--mode=client", f"--connect={r.endpoint}"]
    common = ["paper_loss2", f"--set=run.rate_hz={RATE_HZ}", f"--duration={duration_s}", "--rig", RIG]
    log = tmp / "rig.mcap"
    procs: dict[str, subprocess.Popen[bytes]] = {}
    outs = {n: (tmp / f"{n}.out") for n in ("recorder", "channel", "slave", "master")}
    try:
        procs["recorder"] = subprocess.Popen(
            [TELEOP, "record", f"--log={log}", "--rig", RIG, *bus, f"--zenoh-config={b.client_configs['recorder']}"],
            start_new_session=True,
            stdout=outs["recorder"].open("wb"),
            stderr=subprocess.STDOUT,
        )
        for role in ("channel", "slave", "master"):
            procs[role] = subprocess.Popen(
                [TELEOP, role, *common, *bus, f"--zenoh-config={b.client_configs[role]}"],
                start_new_session=True,
                stdout=outs[role].open("wb"),
                stderr=subprocess.STDOUT,
            )
        sent = _intrude(b, r.endpoint, lambda: procs["slave"].poll() is not None)
        for role in ("master", "slave", "channel"):
            assert procs[role].wait(timeout=30) == 0, outs[role].read_text()[-1500:]
        assert stop(procs["recorder"], signal.SIGINT, timeout=30) == 0, outs["recorder"].read_text()[-1500:]
    finally:
        for p in procs.values():
            stop(p)
        assert r.close() == 0
    states = read_topics(log)[f"teleop/{RIG}/slave/state"]
    return states, sent, _exit_summary(outs["slave"].read_text())


def _used_intruders(states: list[dict[str, Any]], sent: dict[int, float]) -> list[int]:
    """Ticks at which the slave used one of the intruder's packets: the packet it used (rx_seq) had the
    intruder's t (the state's t minus rx_age_us), not the relay's seq·dt."""
    used = []
    for m in states:
        seq = m["rx_seq"]
        if seq >= 0 and seq in sent:
            t_used = m["t"] - m["rx_age_us"] * 1e-6
            if abs(t_used - sent[seq]) < 0.1 * DT:
                used.append(m["seq"])
    return used


def test_intruder_cannot_drive_the_slave(tmp_path: Path) -> None:
    states, sent, summary = _attacked_rig(tmp_path, acl=True, duration_s=5.0)
    assert len(sent) > 100  # the intruder kept publishing from t = 1 s to the end (as fast as it could)
    # never used: no state of the slave shows one of its packets, and none even reached it
    assert _used_intruders(states, sent) == []
    assert summary["rx"]["bad"] == 0 and summary["rx"]["stale"] == 0, summary
    # unaffected: the slave moves as in the offline simulator of the same scenario, far from thrown away
    from teleop.scenarios import path as scenario_path
    from teleop.shared.core.config import load_scenario
    from teleop.shared.core.sim import simulate

    sim = simulate(load_scenario(scenario_path("paper_loss2"), [f"run.rate_hz={RATE_HZ}", "run.duration_s=5"]))
    t = np.array([m["t"] for m in states])
    q = np.array([m["q"][0] for m in states])
    assert np.max(np.abs(q - np.interp(t, sim.t, sim.q_s[:, 0]))) < 0.1
    # and the legitimate rig works: coupled through the relay, states logged over TLS at the rig's rate
    assert np.mean(np.array([m["rx_seq"] for m in states]) >= 0) > 0.5
    assert len(states) >= 0.8 * RATE_HZ * 5


def test_without_access_control_the_intruder_drives_the_slave(tmp_path: Path) -> None:
    """The same attack with access control off (TLS and passwords still on): the probes above see it."""
    states, sent, summary = _attacked_rig(tmp_path, acl=False, duration_s=3.0)
    during = [m for m in states if m["t"] > 1.2]
    # (exactly 0 with access control; here a large share, as fast as a loaded host lets the intruder send)
    assert len(_used_intruders(during, sent)) > 0.2 * len(during)
    assert summary["rx"]["stale"] > 0  # the relay's packets were superseded by the intruder's
    assert max(abs(m["q"][0]) for m in states) > 2.0  # thrown far off (it stays within ±0.5 otherwise)


# --- channel/set as a query (docs/live.md) ----------------------------------------------------------


def _ask(b: Bundle, role: str, endpoint: str, change: dict[str, Any]) -> list[dict[str, Any]]:
    """``get teleop/<rig>/channel/set`` with ``change`` as the payload, authenticated as ``role``;
    returns the replies that came (the relay's settings messages)."""
    with _session(b, role, endpoint) as s:
        time.sleep(0.3)  # the router's declarations reach a new client at once; leave it a moment
        replies = s.get(f"teleop/{RIG}/channel/set", payload=json.dumps(change), timeout=2.0)
        return [json.loads(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]


def test_the_dashboard_may_ask_channel_set_and_nobody_else(secure: tuple[Bundle, Router], tmp_path: Path) -> None:
    """The query form of ``channel/set``: the dashboard's get reaches the relay's queryable and its reply
    comes back through the router; the same get from the recorder or the master (no right to change the
    channel) is dropped by the router, and the relay's settings stay as the dashboard left them."""
    b, r = secure
    bus = ["--mode=client", f"--connect={r.endpoint}", "--rig", RIG]
    common = ["paper_loss2", "--set=run.rate_hz=250", "--duration=60", *bus]
    procs: dict[str, subprocess.Popen[bytes]] = {}
    outs = {n: tmp_path / f"{n}.out" for n in ("channel", "master")}
    try:
        for role in ("channel", "master"):  # the relay answers once it has the master's epoch
            procs[role] = subprocess.Popen(
                [TELEOP, role, *common, f"--zenoh-config={b.client_configs[role]}"],
                start_new_session=True,
                stdout=outs[role].open("wb"),
                stderr=subprocess.STDOUT,
            )
        deadline = time.monotonic() + 40
        answered: list[dict[str, Any]] = []
        while not answered and time.monotonic() < deadline:
            assert all(p.poll() is None for p in procs.values()), {n: o.read_text()[-800:] for n, o in outs.items()}
            answered = _ask(b, "dashboard", r.endpoint, {"rate": 0.05, "id": "acl-1"})
        assert answered, {n: o.read_text()[-800:] for n, o in outs.items()}
        assert answered[0]["ok"] is True and answered[0]["id"] == "acl-1", answered
        assert answered[0]["loss"]["rate"] == 0.05
        for role in ("recorder", "master", "slave"):
            assert _ask(b, role, r.endpoint, {"rate": 0.3, "id": f"from-{role}"}) == [], role
        after = _ask(b, "dashboard", r.endpoint, {"id": "acl-2"})  # nothing to change: a rejection, answered
        assert len(after) == 1 and after[0]["id"] == "acl-2" and after[0]["ok"] is False, after
        assert after[0]["loss"]["rate"] == 0.05  # none of the others' requests reached the relay
        for role, p in procs.items():
            p.send_signal(signal.SIGINT)
            assert p.wait(timeout=30) == 0, outs[role].read_text()[-1500:]
    finally:
        for p in procs.values():
            stop(p)


@pytest.mark.parametrize("role", ["master", "channel"])
def test_two_claims_at_once_over_the_secure_bus_leave_one(secure: tuple[Bundle, Router], role: str) -> None:
    """Two processes of one role whose sessions open together through the secure router: neither has a
    token while the other looks, so only their ``claim/<role>`` queries can tell them apart (shared/runtime/bus.py
    ``Bus.claim_role``). With those queries dropped by the router, both kept the role."""
    from teleop.shared.runtime.bus import Bus
    from tests.live_util import claim_together

    b, r = secure

    def args() -> argparse.Namespace:
        conf = str(b.client_configs[role])
        return argparse.Namespace(rig=RIG, mode="client", connect=[r.endpoint], listen=[], zenoh_config=conf)

    buses = [Bus(BusSettings.of(args()), role), Bus(BusSettings.of(args()), role)]
    try:
        outcome = claim_together(buses)
        assert "no answer" not in outcome, outcome
        assert sorted(o == "kept" for o in outcome) == [False, True], outcome
    finally:
        for bus in buses:
            bus.close()


# --- the certificates themselves ------------------------------------------------------------------


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")
def test_certs_pass_openssl_strict_verification(tmp_path: Path) -> None:
    """Every certificate ``teleop certs`` writes verifies against its CA with ``openssl verify
    -x509_strict`` (RFC 5280: Subject and Authority Key Identifiers, CA basic constraints and key usage),
    the tools stricter than Zenoh's TLS stack apply, and each leaf is for what it is used for."""
    from tests.cli_util import teleop

    out = tmp_path / "certs"
    r = teleop("certs", "--out", str(out))
    assert r.returncode == 0, r.stderr
    ca = out / "ca.pem"
    leaves = sorted(p for p in out.glob("*.pem") if p.name != "ca.pem")
    assert {p.stem for p in leaves} == {"router", *ROLES}, leaves
    for cert in [ca, *leaves]:
        v = subprocess.run(
            ["openssl", "verify", "-x509_strict", "-CAfile", str(ca), str(cert)],
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert v.returncode == 0 and v.stdout.strip() == f"{cert}: OK", f"{cert.name}: {v.stdout}{v.stderr}"
    # the purpose is checked too: the router's certificate serves, the roles' certificates are clients
    for cert, purpose in [(out / "router.pem", "sslserver"), *((out / f"{role}.pem", "sslclient") for role in ROLES)]:
        v = subprocess.run(
            ["openssl", "verify", "-x509_strict", "-purpose", purpose, "-CAfile", str(ca), str(cert)],
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert v.returncode == 0, f"{cert.name} as {purpose}: {v.stdout}{v.stderr}"
