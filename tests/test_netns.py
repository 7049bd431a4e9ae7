"""The compose topology on one machine without Docker: one network namespace per service.

Each service of docker/docker-compose.yml gets its own namespace and address on a private bridge
(tests/netns_util.py), and runs the very command its container runs (`teleop <command>`, with the
container paths mapped to the files compose would mount), one at a time, each started only once the
compose health check of the previous one passes, run inside its namespace. The router container's
zenohd is replaced by a Python router reading the same docker/zenoh/router.json5. Every component
reaches the others only through `tcp/router:7447`.

Needs root and `ip netns` (skipped with the reason otherwise); CI runs it as root.
"""

from __future__ import annotations

import json
import re
import signal
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.netns_util import (
    Topology,
    compose_services,
    container_paths,
    host_argv,
    netns_unavailable,
    router_argv,
    stop,
    wait_for,
)

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = ROOT / "docker" / "docker-compose.yml"
SECURE = ROOT / "docker" / "secure" / "compose.yml"
BIN = Path(sys.executable).parent
TELEOP = str(BIN / "teleop")
HEALTHCHECK = "/usr/local/lib/teleop/healthcheck.py"  # its path in the image; here the repo's copy
DURATION_S = 6.0
RIG = "demo"
# Chosen the way a user chooses one: TELEOP_SCENARIO_DIR is mounted at /scenarios and TELEOP_SCENARIO
# names the file in it. Free motion, so the slave visibly follows the master (docs/design.md §3 item 1): from
# 0.5 to about 1.2 after the operator's pulse (offline simulator); uncoupled it would decay towards 0.
# 500 Hz rather than 1 kHz: this test is about the topology, and it must hold on a loaded 2-core host.
SCENARIO = """\
[run]
duration_s = 40.0
rate_hz = 500
[robot]
model = "mass"
mass = 1.0
[master]
q0 = [0.0]
[slave]
q0 = [0.5]
[control]
b = 1.2
lam = 1.0
[operator]
kind = "pulse"
amplitude = 2.0
start_s = 1.0
width_s = 1.0
[environment]
kind = "free"
[channel.loss]
model = "pulse"
period_s = 10.0
rate = 0.02
"""

_why = netns_unavailable()
pytestmark = [
    pytest.mark.netns,
    pytest.mark.live,
    pytest.mark.rig,
    pytest.mark.skipif(_why is not None, reason=f"network namespaces unavailable: {_why}"),
]


def _service_paths(files: list[Path], svc: dict[str, Any], runs: Path, secrets: Path | None) -> dict[str, str]:
    """Container path → host path: compose's bind mounts and named volumes, and its secrets (each at
    /run/secrets/<name>) taken from the bundle directory."""
    paths = container_paths(files[0], svc, {"runs": str(runs)})
    for name in svc.get("secrets", []):
        assert secrets is not None
        paths[f"/run/secrets/{name}"] = str(secrets / name)
    return paths


def _healthcheck_argv(svc: dict[str, Any], paths: dict[str, str]) -> list[str]:
    """The service's compose health check, as a command for this machine."""
    test = [str(t) for t in svc["healthcheck"]["test"]]
    assert test[0] == "CMD" and test[1] == "python" and test[2] == HEALTHCHECK, test
    return [sys.executable, str(ROOT / "docker" / "healthcheck.py"), *host_argv(test[3:], paths)]


def _tcp_up(topo: Topology, frm: str, host: str, port: int) -> bool:
    probe = f"import socket; socket.create_connection(({host!r}, {port}), timeout=1).close()"
    return topo.run(frm, [sys.executable, "-c", probe], timeout=10).returncode == 0


def _log_file(runs: Path) -> Path:
    files = sorted(runs.glob("*.mcap"))
    assert len(files) == 1, files
    return files[0]


# A stranger on the rig's network: reaches the router's port, has no certificate or password.
STRANGER = """
import sys, zenoh
c = zenoh.Config()
c.insert_json5("mode", '"client"')
c.insert_json5("connect/endpoints", '["tls/router:7447"]')
c.insert_json5("connect/timeout_ms", "2000")
c.insert_json5("scouting/multicast/enabled", "false")
if len(sys.argv) > 1:
    c.insert_json5("transport/link/tls/root_ca_certificate", '"%s"' % sys.argv[1])
try:
    zenoh.open(c).close()
except zenoh.ZError:
    sys.exit(3)
"""


def _run_topology(tmp_path: Path, files: list[Path], secrets: Path | None) -> tuple[dict[str, Any], Path]:
    """Every service of the compose files in its own namespace, started one at a time behind its health
    check; the sites and relay run DURATION_S of rig time; then the recorder is stopped the way
    `docker compose down` stops it. Returns the recorder's log (topic → payloads) and the output dir."""
    from mcap.reader import make_reader

    from teleop.shared.log.mcaplog import read_topics

    scenarios = tmp_path / "scenarios"
    scenarios.mkdir()
    (scenarios / "follow.toml").write_text(SCENARIO)
    env = {"TELEOP_SCENARIO_DIR": str(scenarios), "TELEOP_SCENARIO": "/scenarios/follow.toml", "TELEOP_RIG": RIG}
    services = compose_services(files, env=env)
    assert services["master"]["command"][1] == "/scenarios/follow.toml"
    runs = tmp_path / "runs"
    runs.mkdir()
    logs = tmp_path / "logs"
    logs.mkdir()
    order = ["recorder", "channel", "slave", "master"]
    # the sites and the relay end the run themselves; the recorder is stopped as `docker compose down` does
    extra = {name: ["--duration", str(DURATION_S)] for name in ("channel", "slave", "master")}
    procs: dict[str, Any] = {}
    with Topology(["router", *order, "stranger"]) as topo:
        # the router container runs zenohd -c CONFIG; here a Python router reads the same file
        rcmd = [str(a) for a in services["router"]["command"]]
        router_conf = host_argv([rcmd[rcmd.index("-c") + 1]], _service_paths(files, services["router"], runs, secrets))
        procs["router"] = topo.popen(
            "router", router_argv(router_conf[0]), stdout=(logs / "router.out").open("wb"), stderr=subprocess_stdout()
        )
        assert wait_for(lambda: _tcp_up(topo, "master", "router", 7447), 20), "router not reachable as router:7447"
        for name in order:
            svc = services[name]
            paths = _service_paths(files, svc, runs, secrets)
            argv = [TELEOP, *host_argv([str(a) for a in svc["command"]], paths), *extra.get(name, [])]
            stray = [a for a in argv if any(p in a for p in ("=/runs", "=/scenarios", "=/run/")) or a[:2] == "/r"]
            assert not stray, f"{name}: container paths left unmapped: {stray}"
            procs[name] = topo.popen(name, argv, stdout=(logs / f"{name}.out").open("wb"), stderr=subprocess_stdout())
            check = _healthcheck_argv(svc, paths)
            healthy = wait_for(lambda c=check, n=name: topo.run(n, c, timeout=15).returncode == 0, 40, interval=0.5)
            assert healthy, f"{name} never passed its compose health check; {_tail(logs / f'{name}.out')}"
        if secrets is not None:
            # while the rig runs: a stranger on the network, with nothing or with only the public CA
            for args in ([], [str(secrets / "ca.pem")]):
                r = topo.run("stranger", [sys.executable, "-c", STRANGER, *args], timeout=30)
                assert r.returncode == 3, (args, r.returncode, r.stderr[-500:])
        for name in ("master", "slave", "channel"):
            try:
                rc = procs[name].wait(timeout=DURATION_S + 30)
            except Exception:
                rc = None
            assert rc == 0, f"{name} exited {rc}; {_tail(logs / f'{name}.out')}"
        # `docker compose down`: the recorder's stop_signal, then its grace period
        rec = services["recorder"]
        grace_s = float(str(rec["stop_grace_period"]).rstrip("s"))
        rc = stop(procs["recorder"], signal.Signals[rec["stop_signal"]], timeout=grace_s)
        assert rc == 0, _tail(logs / "recorder.out")
        assert stop(procs["router"]) == 0
        assert len(set(topo.addr.values())) == len(topo.addr)
    with _log_file(runs).open("rb") as f:
        assert make_reader(f).get_summary() is not None  # a finished MCAP file (summary written)
    return read_topics(_log_file(runs)), logs


def _check_rig(log: dict[str, Any], logs: Path, scenarios_dir: Path) -> None:
    from teleop.shared.core.config import load_scenario

    s = load_scenario(scenarios_dir / "follow.toml", [f"run.duration_s={DURATION_S}"])
    rate_hz = s.run.rate_hz
    states = {site: log[f"teleop/{RIG}/{site}/state"] for site in ("master", "slave")}
    for site, msgs in states.items():
        t = np.array([m["t"] for m in msgs])
        seq = np.array([m["seq"] for m in msgs])
        span = t.max() - t.min()
        assert span > DURATION_S - 1.0, (site, span)
        # full rate: one state per tick (1/rate_hz apart), each once, and (nearly) every state the site
        # says it published is in the log. On an idle host that is all of them; on a 2-core host
        # overloaded by other work, the DROP congestion control of the data path sheds some at a queue
        # (counted here, never waited for), and a late site skips ticks (it counts them).
        assert np.median(np.diff(t)) == pytest.approx(1.0 / rate_hz), site
        assert len(np.unique(seq)) == len(msgs), site
        published = _exit_summary(logs / f"{site}.out")["ticks"]
        assert len(msgs) <= published
        assert len(msgs) >= 0.85 * published, (site, len(msgs), published)
        assert len(msgs) >= 0.8 * span * rate_hz, (site, len(msgs), span)
    # the slave tracks the master. (Not compared tick by tick with the simulator: on an overloaded host
    # lost packets and late ticks change the free-motion trajectory itself, though not the tracking.)
    qm = np.array([m["q"][0] for m in states["master"]])
    ts = np.array([m["t"] for m in states["slave"]])
    qs = np.array([m["q"][0] for m in states["slave"]])
    rise = qs[ts > 2.0].max() - np.interp(2.0, ts, qs)
    assert rise > 0.15, rise  # pulled up after the master's pulse (uncoupled it only decays: rise 0)
    err_end = abs(qm[-1] - qs[-1])
    assert err_end < 0.25, (qm[-1], qs[-1])  # from 0.5 apart at t = 0 (sim: 0.06 at t = 6 s)


def test_rig_across_namespaces(tmp_path: Path) -> None:
    """docker/docker-compose.yml: plain TCP through the router."""
    log, logs = _run_topology(tmp_path, [COMPOSE], secrets=None)
    _check_rig(log, logs, tmp_path / "scenarios")


def test_secure_rig_across_namespaces(tmp_path: Path) -> None:
    """With docker/secure/compose.yml: TLS to `router` (its certificate's name is checked), mutual TLS
    and a password per component, the router's access control; a stranger in its own namespace is
    refused while the rig runs."""
    from teleop.shared.runtime.security import write_bundle

    # the processes see the bundle where it is (compose mounts it at /run/secrets instead)
    bundle = write_bundle(tmp_path / "certs")
    log, logs = _run_topology(tmp_path, [COMPOSE, SECURE], secrets=bundle.out_dir)
    _check_rig(log, logs, tmp_path / "scenarios")


def _exit_summary(path: Path) -> dict[str, Any]:
    """The ``stopped: {...}`` line a site prints when it ends (ticks published, lateness, rx counts)."""
    found = re.findall(r"stopped: (\{.*\})", path.read_text(errors="replace"))
    assert found, f"no exit summary in {path.name}: {_tail(path)}"
    summary: dict[str, Any] = json.loads(found[-1])
    return summary


def subprocess_stdout() -> int:
    import subprocess

    return subprocess.STDOUT


def _tail(path: Path, n: int = 1500) -> str:
    try:
        return path.read_text(errors="replace")[-n:]
    except OSError:
        return ""
