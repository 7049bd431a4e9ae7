"""``teleop up [SCENARIO] [--duration S] [--log PATH] [--no-dashboard] [--port N]``: the whole live rig.

Starts a router, then the recorder, the relay, the slave, the master and the dashboard (when
``teleop dashboard`` exists) together, each as its own OS process in its own session, on 127.0.0.1
with free ports.
Every process listens on its own endpoint and connects to the router (discovery) and to every other
process directly, so the 1 kHz data path is peer to peer and the router stays out of it.

The master takes the rig's epoch only once the others are alive on the bus (their liveliness
tokens; its ``--wait-for``), so the rig's t = 0 (announced by the master,
:mod:`teleop.shared.runtime.epoch`) finds everyone ticking. With
``--duration`` the sites and the relay stop themselves at rig time S; Ctrl-C (SIGINT) or SIGTERM
stops everything: sites, relay and dashboard first, then the recorder (it writes what is still
arriving, for at most its ``--drain-s``, then finishes its file), then the router. The exit status is
0 if every child exited 0, 1 if one failed (it is named), 3 if the recorder lost messages (its end
line and up's say how many, per topic). A ``--log`` another writer is writing is refused at once.

Without arguments: the paper's 2 % loss demo (``paper_loss2``) until Ctrl-C, logged under ``runs/``.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from teleop.cli.main import PARENT_ENV
from teleop.shared.core.errors import check_not_input, check_writable

STOP_ORDER = (("master", "slave", "channel", "dashboard"), ("recorder",), ("router",))
EXIT_LOST = 3  # the recorder lost messages (teleop.cli.record.EXIT_LOST): up exits with it too


def add_arguments(p: argparse.ArgumentParser) -> None:
    from teleop.cli.rig_args import PORT, POSITIVE, RT_PRIORITY, SPIN_US, number

    p.add_argument(
        "scenario",
        nargs="?",
        default="paper_loss2",
        help="scenario TOML file or shipped name (default: paper_loss2, the paper's 2 %% loss demo)",
    )
    p.add_argument(
        "--duration", type=POSITIVE, metavar="S", help="run for S seconds of rig time (default: until Ctrl-C)"
    )
    p.add_argument("--log", metavar="PATH", help="MCAP log to write (default: runs/<rig>-<YYYYmmdd-HHMMSS>.mcap)")
    p.add_argument("--no-dashboard", action="store_true", help="do not start the dashboard")
    p.add_argument("--port", type=PORT, default=8080, help="the dashboard's HTTP port (default: 8080)")
    p.add_argument("--rig", default="demo", help="rig name: topics are teleop/<rig>/... (default: demo)")
    p.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="override a scenario field in every process, e.g. --set channel.loss.rate=0.05",
    )
    p.add_argument(
        "--router", metavar="ENDPOINT", help="use this running router (e.g. another rig's) instead of starting one"
    )
    p.add_argument(
        "--router-listen",
        metavar="ENDPOINT",
        help="endpoint of the router it starts (default: tcp/127.0.0.1:<free port>)",
    )
    p.add_argument("--zenoh-config", metavar="FILE.json5", help="zenoh configuration passed to every process")
    p.add_argument(
        "--rt-priority",
        type=RT_PRIORITY,
        default=10,
        metavar="N",
        help="SCHED_FIFO priority for the sites and the relay where allowed (default 10; 0: normal scheduling)",
    )
    p.add_argument("--spin-us", type=SPIN_US, metavar="US", help="the sites' spin before each deadline (default 50)")
    p.add_argument(
        "--start-timeout",
        type=number(1.0, 3600.0),
        default=90.0,
        metavar="S",
        help="how long the processes may take to come up (default 90: a cold numba cache)",
    )


def free_endpoint() -> str:
    from teleop.shared.runtime.ports import free_port

    return f"tcp/127.0.0.1:{free_port()}"


@dataclass
class Child:
    role: str
    argv: list[str]
    proc: subprocess.Popen[bytes] | None = None
    expected_exit: bool = False  # it was told to stop (or to stop by itself at --duration)
    rc: int | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def start(self) -> None:
        # The child asks the kernel for SIGUSR1 if this process dies, even by SIGKILL (teleop.cli.main).
        env = {**os.environ, PARENT_ENV: str(os.getpid())}
        self.proc = subprocess.Popen(self.argv, start_new_session=True, stdin=subprocess.DEVNULL, env=env)

    def poll(self) -> int | None:
        """Its exit status once it exited, a signal death as the shell says it (128 + N)."""
        if self.proc is not None and self.rc is None:
            rc = self.proc.poll()
            self.rc = 128 - rc if rc is not None and rc < 0 else rc
        return self.rc

    def send_signal(self, sig: int) -> None:
        if self.proc is not None and self.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(sig)


_HOST_PORT = re.compile(r"^[A-Za-z0-9-]+/(\[[0-9a-fA-F:.]+(%[^\]]+)?\]|[^/:\[\]]+):(\d{1,5})$")


def _locator(endpoint: str) -> str:
    """The endpoint without its ``?metadata`` and ``#config`` parts (``tcp/h:7447#iface=lo``)."""
    return re.split(r"[?#]", endpoint, maxsplit=1)[0]


def _check_endpoints(args: argparse.Namespace, router_ep: str) -> int:
    """--router / --router-listen must be <protocol>/<host>:<port> (up waits for that port), and the
    zenoh configuration (with --zenoh-config) must load: one line, exit 2, nothing started. Returns
    the router's port."""
    from teleop.shared.core.errors import UserError
    from teleop.shared.runtime.session import BusSettings, make_config

    flag = "--router" if args.router else "--router-listen"
    m = _HOST_PORT.match(_locator(router_ep))
    if not m or not 0 < int(m.group(3)) < 65536:
        raise UserError(f"{flag} {router_ep!r}: expected <protocol>/<host>:<port>, e.g. tcp/127.0.0.1:7447")
    make_config(BusSettings(mode="client", connect=(router_ep,), zenoh_config=args.zenoh_config))
    if args.router_listen and not args.router and _locator(router_ep).split("/", 1)[0] in ("tcp", "tls"):
        _check_port_free(router_ep, m.group(1).strip("[]"), int(m.group(3)))
    return int(m.group(3))


def _check_port_free(endpoint: str, host: str, port: int) -> None:
    """The router up would start must be able to listen there: a port another program holds was
    reported, 10 s later, as "cannot reach the router"."""
    import socket

    from teleop.shared.core.errors import UserError

    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError):
        return  # the router's own error names it
    family, kind, proto, _name, addr = infos[0]
    with socket.socket(family, kind, proto) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the router's own listener
        try:
            sock.bind(addr)
        except OSError as e:
            raise UserError(f"--router-listen {endpoint}: cannot listen there: {e.strerror or e}") from None


def _wait_port(endpoint: str, timeout_s: float, child: Child, stop: Any = None) -> bool:
    """Until ``endpoint`` accepts a connection (True), ``child`` exits, the time is up or a stop."""
    import socket

    host, _, port = _locator(endpoint).split("/", 1)[1].rpartition(":")
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if child.poll() is not None or (stop is not None and stop):
            return False
        try:
            with socket.create_connection((host.strip("[]"), int(port)), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


def _dashboard_takes(option: str) -> bool:
    """Whether ``teleop dashboard`` accepts ``option VALUE`` (its flags are its author's to change)."""
    from teleop.cli.main import COMMANDS

    mod = importlib.import_module(COMMANDS["dashboard"][0])
    p = argparse.ArgumentParser(add_help=False)
    mod.add_arguments(p)
    _known, unknown = p.parse_known_args([option, "x"])
    return not unknown


def run(args: argparse.Namespace) -> int:
    from teleop.cli.main import COMMANDS
    from teleop.scenarios import path as scenario_path
    from teleop.shared.core.config import load_scenario
    from teleop.shared.core.errors import UserError
    from teleop.shared.runtime.events import say
    from teleop.shared.runtime.session import check_rig
    from teleop.shared.runtime.signals import StopFlag

    rig = check_rig(args.rig)
    scen = scenario_path(args.scenario)
    s = load_scenario(scen, list(args.set))  # validate once here: a bad file is one line, exit 2
    from teleop.channel.node import check_live
    from teleop.shared.core.forces import OperatorForce

    OperatorForce(s.operator, s.base_dir)  # the operator's trace file, if any, as the master will read it
    check_live(s)  # and what the live relay could not keep up with, before starting anyone
    log = Path(args.log) if args.log else Path("runs") / f"{rig}-{time.strftime('%Y%m%d-%H%M%S')}.mcap"
    check_writable(log, "--log")  # before any process starts
    check_not_input(log, "--log", [scen, *s.input_files])
    dashboard = not args.no_dashboard and "dashboard" in COMMANDS
    stop = StopFlag()
    from teleop.shared.log.mcaplog import log_writer_of  # (after the stop flag: a Ctrl-C during its imports is a stop)

    writer = log_writer_of(log)
    if writer is not None:  # another recorder's live file: its recording must stay whole
        raise UserError(f"--log {log}: is being written by {writer}; choose another file")

    py = [sys.executable, "-m", "teleop.cli"]
    common = ["--rig", rig] + (["--zenoh-config", args.zenoh_config] if args.zenoh_config else [])
    sets = [f"--set={x}" for x in args.set]
    router_ep = args.router or args.router_listen or free_endpoint()
    router_port = _check_endpoints(args, router_ep)  # and the --zenoh-config file: before anything starts
    if args.router_listen:
        from teleop.shared.runtime.ports import reserve_port

        reserve_port(router_port)  # the others' ports must differ
    # Everyone starts at once; the master takes the rig's epoch only once the others are alive
    # (--wait-for), so the first tick has a relay, a slave and a recorder.
    ep = {r: free_endpoint() for r in ("channel", "slave", "recorder", "master")}
    dur = ["--duration", repr(args.duration)] if args.duration is not None else []
    rt = ["--rt-priority", str(args.rt_priority)]
    spin = ["--spin-us", repr(args.spin_us)] if args.spin_us is not None else []

    def bus(role: str) -> list[str]:
        """Listen on its own endpoint; connect to the router and to every other process (a full mesh:
        each pair is linked as soon as the second of the two opens, so no link appears mid-run)."""
        out = ["--listen", ep[role], "--connect", router_ep]
        for other, e in ep.items():
            if other != role:
                out += ["--connect", e]
        return out

    children: dict[str, Child] = {}
    if not args.router:
        children["router"] = Child("router", [*py, "router", "--listen", router_ep, *common])
    children["recorder"] = Child("recorder", [*py, "record", "--log", str(log), *common, *bus("recorder")])
    children["channel"] = Child("channel", [*py, "channel", str(scen), *sets, *dur, *rt, *common, *bus("channel")])
    children["slave"] = Child("slave", [*py, "slave", str(scen), *sets, *dur, *rt, *spin, *common, *bus("slave")])
    if dashboard:
        argv = [*py, "dashboard", "--port", str(args.port), *common, "--connect", router_ep]
        if _dashboard_takes("--scenario"):
            argv += ["--scenario", str(scen)]
        children["dashboard"] = Child("dashboard", argv)
    # Once they are alive, the others hear the new epoch within milliseconds (≈ 60 ms measured on a
    # loaded 2-core host), so the master's 1 s default start delay is shortened.
    wait_for = ["--wait-for", "recorder,channel,slave", "--start-delay", "0.5"]
    children["master"] = Child(
        "master", [*py, "master", str(scen), *sets, *dur, *rt, *spin, *wait_for, *common, *bus("master")]
    )

    say(
        "up",
        f"rig {rig!r}: {args.scenario} at {s.run.rate_hz:g} Hz"
        + (f" for {args.duration:g} s" if args.duration else " until Ctrl-C")
        + f"; log {log}",
    )
    failed: list[str] = []
    session = None
    started = False
    try:
        if "router" in children:
            r = children["router"]
            r.start()
            if not _wait_port(router_ep, 15.0, r):
                failed.append("router")
                raise _Abort(f"the router did not come up on {router_ep}")
        from teleop.shared.runtime.rig_watch import watch_alive

        session, alive = watch_alive(router_ep, rig, args.zenoh_config)
        if args.router:  # a router of someone else's: is this rig already running there?
            busy = _running(alive, stop)
            if busy:
                raise UserError(
                    f"rig {rig!r} is already running on {router_ep} ({', '.join(busy)}); stop it, or use another --rig"
                )
        say("up", f"router {router_ep} (connect other tools here, e.g. teleop dashboard --connect {router_ep})")
        for role in ("recorder", "channel", "slave", "master", "dashboard"):
            if role in children:
                children[role].start()
        _wait_alive(children, alive, ("recorder", "channel", "slave", "master"), args.start_timeout, stop, failed)
        if stop:
            raise _Abort("")
        started = True
        say(
            "up",
            "all processes are up: "
            + ", ".join(f"{c.role} (pid {c.proc.pid})" for c in children.values() if c.proc is not None),
        )
        last_status = time.monotonic()
        while not stop:
            if stop.wait(0.2):
                break
            for c in children.values():
                if c.poll() is not None and not c.expected_exit:
                    if args.duration is not None and c.role in ("master", "slave", "channel") and c.rc == 0:
                        c.expected_exit = True  # stopped by itself at --duration
                        continue
                    if c.role == "router" and _restart_router(c, router_ep, say, stop):
                        continue
                    failed.append(c.role)
                    if c.rc is None:  # a restarted router that never listened
                        raise _Abort(f"the restarted router did not listen on {router_ep}")
                    raise _Abort(f"{c.role} exited with status {c.rc}")
            sites = [children[r] for r in ("master", "slave", "channel")]
            if args.duration is not None and all(c.rc is not None for c in sites):
                break
            if time.monotonic() - last_status >= 10.0:
                last_status = time.monotonic()
                say("up", "alive: " + " ".join(f"{r}{'+' if r in alive else '-'}" for r in children if r != "router"))
    except _Abort as e:
        if str(e):
            say("up", f"error: {e}")
    finally:
        if session is not None:
            session.close()
        _stop_all(children, say, signal.SIGINT if started else signal.SIGTERM)
    # Stopped by the user while children were still starting: a child signalled before it had set up
    # its handlers (still in its interpreter's start-up) dies of the signal; that is a stop too.
    clean = {0, None} | ({128 + signal.SIGINT, 128 + signal.SIGTERM} if stop and not started else set())
    lost = children["recorder"].rc == EXIT_LOST  # its file is whole, but not everything put is in it
    for c in children.values():
        if c.rc not in clean and c.role not in failed and not (c.role == "recorder" and lost):
            failed.append(c.role)
    loss = f"; the recorder LOST {_recorder_loss(log)}" if lost else ""
    if failed:
        say("up", "failed: " + ", ".join(f"{r} (status {children[r].rc})" for r in failed) + loss)
        return 1
    if lost:
        say("up", f"done; log {log}{loss}")
        return EXIT_LOST
    say("up", f"done; log {log}" if log.exists() else "done; no log written (stopped before the recorder was up)")
    return 0


def _recorder_loss(log: Path) -> str:
    """``M messages (master/state: k, …)`` from the recorder's account in the log (its ``recorder``
    metadata record), or what can be said without it."""
    import json

    from mcap.reader import make_reader

    try:
        with open(log, "rb") as f:
            for m in make_reader(f).iter_metadata():
                if m.name == "recorder":
                    by_topic = json.loads(m.metadata.get("lost_by_topic", "{}"))
                    silent = json.loads(m.metadata.get("silent", "{}"))
                    detail = ", ".join(f"{t}: {k}" for t, k in by_topic.items())
                    out = f"{m.metadata.get('lost', '?')} messages" + (f" ({detail})" if detail else "")
                    if silent:
                        out += "; went silent with no stopped event: " + ", ".join(
                            f"{t} after seq {v['last_seq']} (up to {v['due_up_to']} ticks due)"
                            for t, v in silent.items()
                        )
                    return out
    except Exception:  # an unreadable log: its own problem, said by whoever reads it
        pass
    return "messages (see its end line above)"


class _Abort(Exception):
    pass


ROUTER_RESTARTS = 3  # a router that dies more often than this within a minute ends the run


def _restart_router(c: Child, router_ep: str, say: Any, stop: Any) -> bool:
    """The router only brings processes together (the data path is peer to peer, and keeps running
    without it): one that died is started again on its endpoint, so late joiners (a dashboard, a
    recorder) find the rig, unless it keeps dying. True if restarted."""
    now = time.monotonic()
    deaths = [t for t in c.extra.get("deaths", []) if now - t < 60.0] + [now]
    c.extra["deaths"] = deaths
    if len(deaths) > ROUTER_RESTARTS:
        return False
    say("up", f"warning: the router exited with status {c.rc}; the rig runs on (peer to peer); restarting it")
    c.rc = None
    c.start()
    if not _wait_port(router_ep, 15.0, c, stop):
        c.poll()
        return bool(stop) and c.rc is None  # stopped meanwhile: the stop goes on as usual
    say("up", f"router {router_ep} is back")
    return True


def _running(alive: set[str], stop: Any, wait_s: float = 1.0) -> list[str]:
    """The rig's master, slave and relay that already hold a liveliness token on the router: the
    tokens come to ``watch_alive``'s subscriber (its history) shortly after it connects, so give them
    ``wait_s``."""
    from teleop.shared.runtime.bus import UNIQUE_ROLES

    deadline = time.monotonic() + wait_s
    while not stop and time.monotonic() < deadline and not set(UNIQUE_ROLES) <= alive:
        stop.wait(0.05)  # the whole second unless all three came: the message names them all
    return [r for r in UNIQUE_ROLES if r in alive]


def _wait_alive(
    children: dict[str, Child], alive: set[str], roles: tuple[str, ...], timeout_s: float, stop: Any, failed: list[str]
) -> None:
    deadline = time.monotonic() + timeout_s
    while not stop:
        if all(r in alive for r in roles):
            return
        for r in roles:
            if children[r].poll() is not None:
                failed.append(r)
                raise _Abort(f"{r} exited with status {children[r].rc} while starting")
        if time.monotonic() > deadline:
            missing = [r for r in roles if r not in alive]
            failed.extend(missing)
            raise _Abort(f"not up after {timeout_s:g} s: {', '.join(missing)}")
        stop.wait(0.1)


def _stop_all(children: dict[str, Child], say: Any, first: int = signal.SIGINT, grace_s: float = 15.0) -> None:
    """``first`` (SIGINT) in order (sites first, recorder, router), escalating to SIGTERM, then SIGKILL.
    While the rig is still starting, ``first`` is SIGTERM: a child still in its interpreter's start-up
    (no handler of its own yet) then ends silently instead of with a KeyboardInterrupt traceback, or a
    "Fatal Python error" in the middle of its imports; one that is further along stops cleanly on
    either."""
    for group in STOP_ORDER:
        members = [children[r] for r in group if r in children and children[r].proc is not None]
        for c in members:
            c.expected_exit = True
            c.send_signal(first)
        for c in members:
            assert c.proc is not None
            for sig, wait_s in ((None, grace_s), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
                if sig is not None and c.poll() is None:
                    say("up", f"{c.role} did not stop; sending {signal.Signals(sig).name}")
                    c.send_signal(sig)
                try:
                    c.rc = c.proc.wait(wait_s)
                    break
                except subprocess.TimeoutExpired:
                    continue
            if c.rc is not None and c.rc < 0:
                c.rc = 128 - c.rc
