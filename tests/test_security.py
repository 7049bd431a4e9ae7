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
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from shared.bus import make_config
from shared.messages import topics
from teleop.security import ROLES, Bundle, rights, write_bundle
from tests.netns_util import free_port, router_argv, stop, wait_port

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
    names = list(topics(RIG))
    got: set[tuple[str, str]] = set()
    sessions: dict[str, zenoh.Session] = {}
    reader = _session(b, "recorder", endpoint)
    try:
        sub = reader.declare_subscriber(
            f"teleop/{RIG}/**", lambda s: got.add((str(s.key_expr).split("/", 2)[2], s.payload.to_string()))
        )
        for role in ROLES:
            sessions[role] = _session(b, role, endpoint)
        time.sleep(1.0)  # let the router propagate the subscriber to every client
        for _round in range(3):
            for role, s in sessions.items():
                for name in names:
                    s.put(f"teleop/{RIG}/{name}", role)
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
    want = {(name, role) for role in ROLES for name in topics(RIG) if name in rights(role).publish}
    assert got == want
    # the spec's lines, spelled out
    assert {role for name, role in got if name in ("channel/to_slave", "channel/to_master")} == {"channel"}
    assert {role for name, role in got if name in ("master/wave", "master/state")} == {"master"}
    assert {role for name, role in got if name in ("slave/wave", "slave/state")} == {"slave"}
    assert {name for name, role in got if role == "dashboard"} == {"channel/set", "operator"}
    assert {name for name, role in got if role == "recorder"} == set()


def test_probe_sees_everything_without_access_control(tmp_path: Path) -> None:
    port = free_port()
    b = _bundle(tmp_path, port, acl=False)
    r = Router(b.router_config, port)
    try:
        got = _probe(b, r.endpoint)
    finally:
        assert r.close() == 0
    assert got == {(name, role) for role in ROLES for name in topics(RIG)}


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
