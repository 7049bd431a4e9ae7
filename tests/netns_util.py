"""Multi-host runs without Docker: one Linux network namespace per service, and the compose file's
commands run in them.

``Topology(["router", "master", ...])`` creates (as root) a private "switch" namespace holding a bridge,
and one namespace per service joined to it by a veth pair, with its own address on 10.77.0.0/24 and a
``/etc/netns/<ns>/hosts`` that resolves every service name (so ``tcp/router:7447`` works verbatim, as
in the containers). Nothing touches the host's own interfaces: the bridge and every veth end live in
namespaces this object created, and ``close()`` kills what it started and deletes all of it.

``compose_services(path)`` reads docker/docker-compose.yml the way ``docker compose`` would for the
parts we use (``${VAR:-default}`` interpolation, YAML anchors and merge keys), so the tests run exactly
the commands the containers run.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

SUBNET = "10.77.0"
ETC_NETNS = Path("/etc/netns")
PREFIX = "teleop-test-"  # namespaces are named PREFIX<pid of the test process>-<service>


def remove_stale() -> list[str]:
    """Delete namespaces (and their /etc/netns entries) left by a test process that was killed before
    its cleanup ran: ours by name, and their creator's PID is gone."""
    r = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True)
    removed = []
    for line in r.stdout.splitlines():
        name = line.split()[0] if line.split() else ""
        m = re.fullmatch(re.escape(PREFIX) + r"(\d+)-[\w-]+", name)
        if m is None or Path(f"/proc/{m.group(1)}").exists():
            continue
        pids = subprocess.run(["ip", "netns", "pids", name], capture_output=True, text=True).stdout.split()
        for pid in pids:
            with contextlib.suppress(ProcessLookupError, ValueError):
                os.kill(int(pid), signal.SIGKILL)
        subprocess.run(["ip", "netns", "del", name], capture_output=True)
        shutil.rmtree(ETC_NETNS / name, ignore_errors=True)
        removed.append(name)
    return removed


def netns_unavailable() -> str | None:
    """Why namespace tests cannot run here, or None if they can."""
    if os.geteuid() != 0:
        return "needs root (ip netns add, veth, bridge)"
    if shutil.which("ip") is None:
        return "needs iproute2 (`ip` not found)"
    name = f"{PREFIX}{os.getpid()}-probe"
    r = subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True)
    if r.returncode != 0:
        return f"`ip netns add` failed: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", name], capture_output=True)
    return None


def _ip(*args: str) -> None:
    r = subprocess.run(["ip", *args], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")


@dataclass
class Topology:
    """Namespaces ``<prefix>-<service>`` on one bridge; service i gets 10.77.0.(i + 2)."""

    services: Sequence[str]
    prefix: str = field(default_factory=lambda: f"{PREFIX}{os.getpid()}")
    ns: dict[str, str] = field(default_factory=dict, init=False)
    addr: dict[str, str] = field(default_factory=dict, init=False)
    procs: list[subprocess.Popen[bytes]] = field(default_factory=list, init=False)
    _made_etc: bool = field(default=False, init=False)

    @property
    def switch(self) -> str:
        return f"{self.prefix}-switch"

    def __enter__(self) -> Topology:
        try:
            self._create()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _create(self) -> None:
        remove_stale()
        sw = self.switch
        self.ns["switch"] = sw
        _ip("netns", "add", sw)
        _ip("-n", sw, "link", "set", "lo", "up")
        _ip("-n", sw, "link", "add", "br0", "type", "bridge")
        _ip("-n", sw, "link", "set", "br0", "up")
        for i, svc in enumerate(self.services):
            ns = f"{self.prefix}-{svc}"
            self.ns[svc] = ns
            self.addr[svc] = f"{SUBNET}.{i + 2}"
            _ip("netns", "add", ns)
            port = f"p{i}"  # the switch side of the cable; names are per namespace
            _ip("-n", sw, "link", "add", port, "type", "veth", "peer", "name", "eth0", "netns", ns)
            _ip("-n", sw, "link", "set", port, "master", "br0")
            _ip("-n", sw, "link", "set", port, "up")
            _ip("-n", ns, "addr", "add", f"{self.addr[svc]}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        self._made_etc = not ETC_NETNS.exists()
        hosts = "127.0.0.1 localhost\n" + "".join(f"{a} {s}\n" for s, a in self.addr.items())
        for svc in self.services:
            d = ETC_NETNS / self.ns[svc]
            d.mkdir(parents=True, exist_ok=True)
            (d / "hosts").write_text(hosts)

    def popen(
        self, service: str, argv: Sequence[str], env: Mapping[str, str] | None = None, **kw: Any
    ) -> subprocess.Popen[bytes]:
        """Start ``argv`` inside the service's namespace (``ip netns exec`` execs it: same PID)."""
        p = subprocess.Popen(
            ["ip", "netns", "exec", self.ns[service], *argv],
            start_new_session=True,
            env={**os.environ, **(env or {})},
            **kw,
        )
        self.procs.append(p)
        return p

    def run(self, service: str, argv: Sequence[str], timeout: float = 30) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            ["ip", "netns", "exec", self.ns[service], *argv], capture_output=True, text=True, timeout=timeout
        )

    def close(self) -> None:
        for p in self.procs:
            stop(p)
        self.procs.clear()
        for ns in self.ns.values():
            # anything still inside one of *our* namespaces is ours: end it by PID
            r = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True)
            for pid in r.stdout.split():
                with contextlib.suppress(ProcessLookupError, ValueError):
                    os.kill(int(pid), signal.SIGKILL)
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
            shutil.rmtree(ETC_NETNS / ns, ignore_errors=True)
        self.ns.clear()
        if self._made_etc and ETC_NETNS.is_dir() and not any(ETC_NETNS.iterdir()):
            ETC_NETNS.rmdir()


# A Python zenoh router for a config file, for trees without ``teleop router`` (same behaviour: open the
# session the file describes, run until SIGINT/SIGTERM, close it).
_ROUTER_PY = """
import signal, sys, threading, zenoh
conf = zenoh.Config.from_file(sys.argv[1])
conf.insert_json5("mode", '"router"')
stop = threading.Event()
for sig in (signal.SIGINT, signal.SIGTERM):
    signal.signal(sig, lambda *_: stop.set())
with zenoh.open(conf) as session:
    print("router", session.info.zid(), flush=True)
    stop.wait()
"""


def router_argv(config: str | Path, python: str | None = None) -> list[str]:
    """The command that runs a Python router from ``config``: ``teleop router --zenoh-config`` when the
    tree has it, else an equivalent one-file script."""
    import sys

    from teleop.cli.main import COMMANDS

    py = python or sys.executable
    if "router" in COMMANDS:
        return [py, "-m", "teleop.cli", "router", "--zenoh-config", str(config)]
    return [py, "-c", _ROUTER_PY, str(config)]


def wait_port(host: str, port: int, timeout: float = 20.0) -> bool:
    import socket

    def up() -> bool:
        try:
            with socket.create_connection((host, port), timeout=0.5):
                return True
        except OSError:
            return False

    return wait_for(up, timeout)


def stop(p: subprocess.Popen[Any], sig: int = signal.SIGTERM, timeout: float = 10.0) -> int | None:
    """Signal one process by PID, wait, then kill it; returns its exit code (None if it had to be killed)."""
    if p.poll() is not None:
        return p.returncode
    try:
        p.send_signal(sig)
        return p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait(timeout=5)
        return None


def wait_for(pred: Any, timeout: float, interval: float = 0.1) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(interval)
    return bool(pred())


# --- the compose file ----------------------------------------------------------------------------

_VAR = re.compile(r"\$(?:\$|\{(?P<name>[A-Za-z_][A-Za-z0-9_]*)(?:(?P<op>:?[-?])(?P<arg>[^}]*))?\})")


def interpolate(text: str, env: Mapping[str, str]) -> str:
    """Compose's variable syntax: ``$$``, ``${VAR}``, ``${VAR:-default}``, ``${VAR-default}``, ``${VAR:?err}``."""

    def sub(m: re.Match[str]) -> str:
        if m.group(0) == "$$":
            return "$"
        name, op, arg = m.group("name"), m.group("op"), m.group("arg") or ""
        val = env.get(name)
        if op in (":-", ":?") and not val:
            if op == ":?":
                raise KeyError(f"{name}: {arg}")
            return arg
        if op in ("-", "?") and val is None:
            if op == "?":
                raise KeyError(f"{name}: {arg}")
            return arg
        return val or ""

    return _VAR.sub(sub, text)


class _Tag:
    """A value tagged ``!reset`` or ``!override`` (compose ≥ 2.24: drop / replace instead of merging)."""

    def __init__(self, tag: str, value: Any) -> None:
        self.tag, self.value = tag, value


class _Loader(yaml.SafeLoader):
    pass


def _tagged(tag: str) -> Any:
    def construct(loader: yaml.SafeLoader, node: yaml.Node) -> _Tag:
        if isinstance(node, yaml.SequenceNode):
            return _Tag(tag, loader.construct_sequence(node, deep=True))
        if isinstance(node, yaml.MappingNode):
            return _Tag(tag, loader.construct_mapping(node, deep=True))
        return _Tag(tag, loader.construct_scalar(node))  # type: ignore[arg-type, unused-ignore]

    return construct


_Loader.add_constructor("!reset", _tagged("!reset"))
_Loader.add_constructor("!override", _tagged("!override"))

# Sequences compose replaces rather than appends when a later file sets them.
_REPLACE = {"command", "entrypoint", "test"}


def _merge(base: Any, over: Any, key: str = "") -> Any:
    if isinstance(over, _Tag):
        return None if over.tag == "!reset" else _strip(over.value)
    if isinstance(base, dict) and isinstance(over, dict):
        out = dict(base)
        for k, v in over.items():
            merged = _merge(base[k], v, k) if k in base else _strip(v)
            if merged is None and isinstance(v, _Tag):
                out.pop(k, None)
            else:
                out[k] = merged
        return out
    if isinstance(base, list) and isinstance(over, list) and key not in _REPLACE:
        return base + [x for x in over if x not in base]
    return _strip(over)


def _strip(v: Any) -> Any:
    if isinstance(v, _Tag):
        return None if v.tag == "!reset" else _strip(v.value)
    if isinstance(v, dict):
        return {k: _strip(x) for k, x in v.items() if not (isinstance(x, _Tag) and x.tag == "!reset")}
    if isinstance(v, list):
        return [_strip(x) for x in v]
    return v


def load_compose(paths: str | Path | Sequence[str | Path], env: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The compose files (``-f a -f b``) as ``docker compose config`` would see them for the parts we
    use: interpolated, anchors and merge keys resolved, later files merged into earlier ones."""
    files = [paths] if isinstance(paths, (str, Path)) else list(paths)
    doc: dict[str, Any] = {}
    for f in files:
        text = interpolate(Path(f).read_text(), env if env is not None else {})
        part = yaml.load(text, Loader=_Loader)
        assert isinstance(part, dict), f
        doc = _merge(doc, part) if doc else _strip(part)
    return doc


def compose_services(
    paths: str | Path | Sequence[str | Path], env: Mapping[str, str] | None = None
) -> dict[str, dict[str, Any]]:
    services = load_compose(paths, env)["services"]
    assert isinstance(services, dict)
    return services


def container_paths(path: str | Path, service: Mapping[str, Any], named: Mapping[str, str]) -> dict[str, str]:
    """Container path → host path for the service's bind mounts (relative to the compose file) and
    named volumes (looked up in ``named``)."""
    base = Path(path).resolve().parent
    out: dict[str, str] = {}
    for v in service.get("volumes", []):
        if isinstance(v, dict):
            src, dst = str(v.get("source", "")), str(v["target"])
        else:
            parts = str(v).split(":")
            src, dst = parts[0], parts[1]
        if src.startswith((".", "/")):
            out[dst] = str((base / src).resolve())
        elif src in named:
            out[dst] = named[src]
    return out


def host_argv(argv: Sequence[str], paths: Mapping[str, str]) -> list[str]:
    """Rewrite container paths in arguments (``/scenarios/x.toml``, ``--out=/runs``) to the host paths
    mounted there."""
    out = []
    for a in argv:
        flag, eq, val = a.partition("=") if a.startswith("--") else ("", "", a)
        for cpath in sorted(paths, key=len, reverse=True):
            c = cpath.rstrip("/")
            if val == c or val.startswith(c + "/"):
                val = paths[cpath] + val[len(c) :]
                break
        out.append(f"{flag}{eq}{val}")
    return out
