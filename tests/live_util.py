"""Helpers for the live-rig tests: real processes on 127.0.0.1 with free ports, started in their own
session and always ended by PID; logs read back with the project's MCAP reader."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from teleop.shared.log.mcaplog import iter_json
from teleop.shared.runtime.ports import free_port

REPO = Path(__file__).resolve().parents[1]
TELEOP = [sys.executable, "-m", "teleop.cli"]


def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def mesh(ep: dict[str, str], role: str, router: str) -> list[str]:
    """Bus flags for ``role``: listen on its endpoint, connect to the router and every other endpoint
    (what ``teleop up`` does: each pair is linked as soon as the second of the two is up)."""
    out = ["--listen", ep[role], "--connect", router]
    for other, e in ep.items():
        if other != role:
            out += ["--connect", e]
    return out


def rig_name(prefix: str = "t") -> str:
    return f"{prefix}{uuid.uuid4().hex[:8]}"


class Proc:
    """One teleop subcommand as a child process (own session, stderr to a file)."""

    def __init__(self, name: str, argv: list[str], log_dir: Path, env: dict[str, str] | None = None) -> None:
        self.name = name
        self.argv = argv
        self.err_path = log_dir / f"{name}.{uuid.uuid4().hex[:4]}.stderr"
        self._err = open(self.err_path, "wb")  # noqa: SIM115 - closed in wait()
        self.p = subprocess.Popen(
            argv,
            cwd=REPO,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=self._err,
            stderr=self._err,
            start_new_session=True,
        )
        self.pid = self.p.pid

    def alive(self) -> bool:
        return self.p.poll() is None

    def send_signal(self, sig: int) -> None:
        if self.p.poll() is None:
            os.kill(self.pid, sig)

    def wait(self, timeout_s: float) -> int:
        try:
            return self.p.wait(timeout_s)
        finally:
            if self.p.poll() is not None:
                self._err.close()

    def stop(self, sig: int = signal.SIGINT, timeout_s: float = 30.0) -> int:
        self.send_signal(sig)
        return self.wait(timeout_s)

    def stderr(self) -> str:
        if not self._err.closed:
            self._err.flush()
        return self.err_path.read_text(errors="replace")

    def kill_group(self) -> None:
        """Last resort: SIGKILL the child's whole session (it is its own process group)."""
        if self.p.poll() is None:
            with suppress(ProcessLookupError):
                os.killpg(self.pid, signal.SIGKILL)
            self.p.wait(10)
        self._err.close()


class Rig:
    """Starts processes and guarantees they are gone at the end (by PID, then by process group)."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.procs: list[Proc] = []

    def start(self, name: str, *args: str) -> Proc:
        p = Proc(name, [*TELEOP, *args], self.log_dir)
        self.procs.append(p)
        return p

    def close(self) -> None:
        for p in self.procs:
            if p.alive():
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 15
        for p in self.procs:
            with suppress(subprocess.TimeoutExpired):
                p.wait(max(0.1, deadline - time.monotonic()))
            p.kill_group()

    def stderr(self) -> str:
        return "\n".join(f"--- {p.name} (rc {p.p.returncode}) ---\n{p.stderr()}" for p in self.procs)


@contextmanager
def rig(log_dir: Path) -> Iterator[Rig]:
    r = Rig(log_dir)
    try:
        yield r
    except BaseException:
        print(r.stderr()[-20000:])  # the processes' side of a failure (shown by pytest)
        raise
    finally:
        r.close()


def _tail(text: str, lines: int = 15) -> str:
    return "\n".join(text.rstrip().splitlines()[-lines:])


def wait_until(
    cond: Callable[[], bool], timeout_s: float, what: str, poll_s: float = 0.1, watch: Sequence[Proc] = ()
) -> None:
    """Poll ``cond`` until it holds. A process in ``watch`` that exits first fails the wait at once; a
    failure names what it waited for and ends with the watched processes' last stderr lines."""

    def fail(why: str) -> AssertionError:
        tails = "".join(f"\n--- {p.name} (rc {p.p.poll()}) ---\n{_tail(p.stderr())}" for p in watch)
        return AssertionError(f"{why} waiting for {what}{tails}")

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return
        dead = [p for p in watch if not p.alive()]
        if dead and not cond():
            raise fail(f"{dead[0].name} exited (rc {dead[0].p.poll()})")
        time.sleep(poll_s)
    raise fail(f"timed out after {timeout_s:g} s")


def wait_for_text(proc: Proc, text: str, timeout_s: float, what: str) -> None:
    """Wait until ``text`` appears on ``proc``'s stderr (fails at once if it exits first)."""
    wait_until(lambda: text in proc.stderr(), timeout_s, what, watch=[proc])


def alive_roles(router: str, rig: str) -> set[str]:
    """Roles whose liveliness token ``teleop/<rig>/alive/<role>`` is visible through ``router``."""
    import json

    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([router]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    try:
        session = zenoh.open(conf)
    except zenoh.ZError:  # the router is not up yet
        return set()
    with session as s:
        return {
            str(r.ok.key_expr).rsplit("/", 1)[-1]
            for r in s.liveliness().get(f"teleop/{rig}/alive/*", timeout=2.0)
            if r.ok
        }


def read_log(path: Path) -> dict[str, list[tuple[int, int, dict[str, Any]]]]:
    """topic → [(log_time_ns, publish_time_ns, payload)] in log order."""
    out: dict[str, list[tuple[int, int, dict[str, Any]]]] = {}
    for topic, lt, pt, msg in iter_json(path):
        out.setdefault(topic, []).append((lt, pt, msg))
    return out


def payloads(log: dict[str, list[tuple[int, int, dict[str, Any]]]], topic: str) -> list[dict[str, Any]]:
    return [m for _lt, _pt, m in log.get(topic, [])]


def seq_gaps(msgs: list[dict[str, Any]]) -> int:
    """Missing seqs between the first and last of a sender's messages."""
    seq = np.array(sorted(m["seq"] for m in msgs))
    return int(np.sum(np.diff(seq) - 1)) if seq.size > 1 else 0


def events(
    log: dict[str, list[tuple[int, int, dict[str, Any]]]], rig: str, source: str | None = None, event: str | None = None
) -> list[dict[str, Any]]:
    return [
        m
        for m in payloads(log, f"teleop/{rig}/events")
        if (source is None or m.get("source") == source) and (event is None or m.get("event") == event)
    ]


def sim_agreement(
    log: dict[str, list[tuple[int, int, dict[str, Any]]]],
    rig: str,
    overrides: list[str],
    duration_s: float,
    scenario: str = "paper_loss2",
    live_rules: bool = False,
) -> dict[str, dict[str, float]]:
    """Per site: RMS of q_live − q_sim over the ticks the log has (matched by state seq), the RMS of
    q_sim itself, and, of the ticks where the simulator used a packet: ``on_time``, the fraction that
    used the simulator's packet or the one before it (a packet one tick late), and ``same_packet``, the
    fraction that used exactly the simulator's packet."""
    from teleop.scenarios import path as scenario_path
    from teleop.shared.core.config import load_scenario
    from teleop.shared.core.sim import simulate

    s = load_scenario(scenario_path(scenario), [*overrides, f"run.duration_s={duration_s}"])
    res = simulate(s, live_rules=live_rules)
    out = {}
    for site, q_sim, rx_sim in (("master", res.q_m, res.rx_seq_m), ("slave", res.q_s, res.rx_seq_s)):
        st = payloads(log, f"teleop/{rig}/{site}/state")
        seq = np.array([m["seq"] for m in st])
        rx = np.array([m["rx_seq"] for m in st])
        q = np.array([m["q"] for m in st])
        ok = seq < q_sim.shape[0]
        d = q[ok] - q_sim[seq[ok]]
        rx_s = rx_sim[seq[ok]]
        expected = rx_s >= 0  # ticks where the simulator had a packet too (not in a loss window)
        used = rx[ok]
        on_time = (used >= 0) & (used >= rx_s - 1)
        out[site] = {
            "rms": float(np.sqrt(np.mean(d**2))),
            "signal_rms": float(np.sqrt(np.mean(q_sim**2))),
            "max": float(np.max(np.abs(d))),
            "on_time": float(np.mean(on_time[expected])) if expected.any() else 0.0,
            "same_packet": float(np.mean((used == rx_s)[expected])) if expected.any() else 0.0,
            "ticks": int(ok.sum()),
        }
    return out


def assert_agrees(agreement: dict[str, dict[str, float]]) -> None:
    """The live trajectories are the simulator's, to a tolerance that depends on how well the rig kept
    time: exact agreement needs every packet in time, and on a machine shared by others it is not."""
    for site, a in agreement.items():
        if a["on_time"] >= 0.95:
            tol = 0.03
        elif a["on_time"] >= 0.8:
            tol = 0.1
        else:  # starved: still bounded and coupled, not the same trajectory
            print(f"note: {site} used a packet in time at only {a['on_time']:.0%} of its ticks (machine busy)")
            tol = 0.5
        assert a["rms"] < tol * a["signal_rms"], (site, a)


@dataclass(frozen=True)
class UpRun:
    """One finished ``teleop up`` run: its rig name, its log, its exit code and its stderr."""

    name: str
    log: Path
    rc: int
    stderr: str


# One `teleop up` run that several test modules only read (tests/conftest.py's `delayed_up_run`): the
# 2 ms delay of tests/test_live_rig.py::test_delayed_packets_go_out_on_their_tick plus a seed, so that
# tests/test_provenance_live.py sees two `--set` overrides and tests/test_foxglove.py a real live log.
DELAYED_UP_SETS = ["channel.delay_s=0.002", "run.seed=3"]
DELAYED_UP_DURATION_S = 5.0


def run_up(log_dir: Path, prefix: str, sets: Sequence[str], duration_s: float) -> UpRun:
    """``teleop up paper_loss2 --no-dashboard --duration DURATION_S`` with ``--set`` overrides, its log in
    ``log_dir``; waits for it to end (up to 120 s) and returns what it left."""
    name = rig_name(prefix)
    log = log_dir / "live.mcap"
    with rig(log_dir) as r:
        up = r.start("up", "up", "paper_loss2", "--log", str(log), "--no-dashboard", "--rig", name,
                     "--duration", f"{duration_s:g}", *[f"--set={x}" for x in sets])  # fmt: skip
        rc = up.wait(120)
        return UpRun(name=name, log=log, rc=rc, stderr=r.stderr())


def claim_together(buses: Sequence[Any]) -> list[str]:
    """Each :class:`teleop.shared.runtime.bus.Bus`'s ``claim_role`` at the same instant (threads behind a barrier):
    per bus, ``"kept"``, its UserError's message, or ``"no answer"`` if it did not return in 30 s."""
    import threading

    from teleop.shared.core.errors import UserError

    outcome: dict[int, str] = {}
    go = threading.Barrier(len(buses))

    def claim(i: int) -> None:
        go.wait()
        try:
            buses[i].claim_role()
            outcome[i] = "kept"
        except UserError as e:
            outcome[i] = str(e)

    threads = [threading.Thread(target=claim, args=(i,)) for i in range(len(buses))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    return [outcome.get(i, "no answer") for i in range(len(buses))]
