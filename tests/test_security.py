"""The secure bus over TLS on loopback: a real router process with the bundle `teleop certs` writes.

- Without the right certificate *and* password nobody gets a session.
- Access control, deny by default: each role's publications reach the rig only on the keys of its
  table (teleop/security.py); with access control switched off the same probe sees every one, so the
  probe can tell the difference.
- The live rig over TLS: a client authenticated as the dashboard publishes on channel/to_slave; the
  slave never uses those packets (its rx_seq never shows them, its position tracks the master's as
  in a clean run), and the rig still works.
"""

from __future__ import annotations

import argparse
import json
import re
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

from shared.bus import free_port, make_config
from shared.messages import topics
from teleop.security import ROLES, Bundle, rights, write_bundle
from tests.netns_util import router_argv, stop, wait_port

pytestmark = pytest.mark.live
RIG = "demo"


def _config(bundle: Bundle | None, role: str | None, endpoint: str, timeout_ms: int = 5000, **tls: Any) -> zenoh.Config:
    """A client config as a component builds it (shared.bus.make_config over the role's file)."""
    args = argparse.Namespace(
        mode="client",
        connect=[endpoint],
        listen=[],
        rig=RIG,
        zenoh_config=str(bundle.client_configs[role]) if bundle and role else None,
    )
    conf = make_config(args)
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
    from shared.mcaplog import read_topics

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
    from shared.config import load_scenario
    from shared.sim import simulate
    from teleop.scenarios import path as scenario_path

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
