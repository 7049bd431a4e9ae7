"""Faults on a live rig (real processes on loopback): the relay, the master and the slave are killed
with SIGKILL and restarted, a recorder is killed and its file recovered."""

from __future__ import annotations

import contextlib
import functools
import json
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from tests.live_util import (
    TELEOP,
    Proc,
    Rig,
    alive_roles,
    endpoint,
    events,
    mesh,
    payloads,
    read_log,
    rig,
    rig_name,
    wait_for_text,
    wait_until,
)

pytestmark = pytest.mark.live

RATE_HZ = 500
WATCHDOG_S = 0.05


def _start(r: Rig, role: str, name: str, router: str, ep: dict[str, str]) -> Proc:
    rate = f"--set=run.rate_hz={RATE_HZ}"
    return r.start(role, role, "paper_loss2", rate, "--rig", name, *mesh(ep, role, router))


def _query(router: str, key: str, payload: str) -> dict[str, Any]:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([router]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf) as z:
        # Every reply, errors too: a query the relay never finalized ends with a timeout error.
        replies = [(r.ok, r.err) for r in z.get(key, payload=payload, timeout=5.0)]
    assert len(replies) == 1 and replies[0][0] is not None, [e.payload.to_bytes() for _, e in replies if e]
    out: dict[str, Any] = json.loads(replies[0][0].payload.to_bytes())
    return out


def _rig_t(epoch_ns: int) -> float:
    return (time.time_ns() - epoch_ns) / 1e9


def _states(log: dict, name: str, site: str) -> dict[str, np.ndarray]:
    st = payloads(log, f"teleop/{name}/{site}/state")
    return {
        "t": np.array([m["t"] for m in st]),
        "seq": np.array([m["seq"] for m in st]),
        "rx": np.array([m["rx_seq"] for m in st]),
        "gone": np.array([m["peer"] == "gone" for m in st]),
        "q": np.array([m["q"][0] for m in st]),
        "r": np.array([m["r"][0] for m in st]),
        "stored": np.array([m["stored"] for m in st]),
    }


def _outage(st: dict[str, np.ndarray], t_kill: float) -> tuple[float, float, np.ndarray]:
    """(rig time of the last tick that used a packet before the outage, first tick reported gone,
    mask of the ticks reported gone in that outage)."""
    after = st["t"] >= t_kill - 0.1
    i_gone = int(np.flatnonzero(after & st["gone"])[0])
    used = np.flatnonzero((st["rx"] >= 0) & (np.arange(st["t"].size) < i_gone))
    t_last = float(st["t"][used[-1]])
    j = i_gone
    while j < st["t"].size and st["gone"][j]:
        j += 1
    mask = np.zeros(st["t"].size, dtype=bool)
    mask[i_gone:j] = True
    return t_last, float(st["t"][i_gone]), mask


def test_kill_restart_relay_master_slave_and_recorder(tmp_path: Path) -> None:
    name = rig_name("f")
    router = endpoint()
    ep = {k: endpoint() for k in ("channel", "slave", "master", "recorder", "recorder2")}
    full, broken, fixed = tmp_path / "full.mcap", tmp_path / "broken.mcap", tmp_path / "fixed.mcap"
    marks: dict[str, Any] = {}
    with rig(tmp_path) as r:
        router_p = r.start("router", "router", "--listen", router)
        rec = r.start("recorder", "record", "--log", str(full), "--rig", name, *mesh(ep, "recorder", router))
        rec2 = r.start("recorder2", "record", "--log", str(broken), "--rig", name, *mesh(ep, "recorder2", router))
        chan = _start(r, "channel", name, router, ep)
        slave = _start(r, "slave", name, router, ep)
        up = [router_p, rec, rec2, chan, slave]
        wait_until(lambda: {"recorder", "channel", "slave"} <= alive_roles(router, name), 90, "rig up", 0.5, up)
        master = _start(r, "master", name, router, ep)
        wait_for_text(master, "epoch_ns", 90, "the master's epoch")
        epoch_ns = int(master.stderr().split("epoch_ns ")[1].split()[0].strip(","))
        wait_until(lambda: _rig_t(epoch_ns) > 3.0, 10, "rig time 3 s")

        # 0. A second master for the running rig is refused (it would drive the slave in turns with the
        # first one), as is a second slave; through the router alone, as a user on another host would.
        dups = {
            role: r.start(
                f"{role}2", role, "paper_loss2", f"--set=run.rate_hz={RATE_HZ}", "--rig", name, "--connect", router
            )
            for role in ("master", "slave")
        }
        for role, dup in dups.items():
            assert dup.wait(90) == 2, dup.stderr()
            assert f"rig {name!r} already has a {role} running" in dup.stderr().strip().splitlines()[-1]

        chan.send_signal(signal.SIGKILL)  # 1. the relay dies ...
        marks["relay_kill"] = _rig_t(epoch_ns)
        chan.wait(10)
        time.sleep(1.0)
        marks["relay_restart"] = _rig_t(epoch_ns)  # ... and comes back
        chan = _start(r, "channel", name, router, ep)
        wait_for_text(chan, "started", 60, "the relay to rejoin")
        time.sleep(1.5)

        rec2.send_signal(signal.SIGKILL)  # 2. a recorder is killed mid-file
        marks["rec_kill_ns"] = time.time_ns()
        rec2.wait(10)

        master.send_signal(signal.SIGKILL)  # 3. the master dies and comes back
        marks["master_kill"] = _rig_t(epoch_ns)
        master.wait(10)
        time.sleep(0.5)
        master = _start(r, "master", name, router, ep)
        wait_for_text(master, "started", 60, "the master to rejoin")
        marks["master_back"] = _rig_t(epoch_ns)
        time.sleep(1.5)

        slave.send_signal(signal.SIGKILL)  # 4. the slave dies and comes back
        marks["slave_kill"] = _rig_t(epoch_ns)
        slave.wait(10)
        time.sleep(0.5)
        slave = _start(r, "slave", name, router, ep)
        wait_for_text(slave, "started", 60, "the slave to rejoin")
        time.sleep(1.5)

        assert "joined the running rig" in master.stderr(), master.stderr()
        marks["stop"] = _rig_t(epoch_ns)  # (the coupling checks end here)

        # 6. The relay, then the slave, stall (SIGSTOP) for a second: what queued up meanwhile in
        # their sockets is old, and no site may resume on it.
        for p, key, stall_s in ((chan, "relay_stall", 1.0), (slave, "slave_stall", 1.5)):
            p.send_signal(signal.SIGSTOP)
            marks[key] = _rig_t(epoch_ns)
            time.sleep(stall_s)  # the slave's 1.5 s: more than the 1 s after which a site skips ticks
            p.send_signal(signal.SIGCONT)
            marks[key + "_end"] = _rig_t(epoch_ns)
            time.sleep(1.0)

        # 5. A loss change at run time, through the queryable: answered, applied, logged.
        change = {"model": "bernoulli", "apply": "drop", "p": 0.3, "id": "f5"}
        marks["change_from"] = _rig_t(epoch_ns)
        reply = _query(router, f"teleop/{name}/channel/set", json.dumps(change))
        assert reply["ok"] is True and reply["id"] == "f5" and reply["loss"]["model"] == "bernoulli", reply
        marks["change"] = _rig_t(epoch_ns)
        time.sleep(1.0)
        rcs = {
            p.name: p.stop(sig, 30)
            for p, sig in ((master, signal.SIGTERM), (slave, signal.SIGINT), (chan, signal.SIGTERM))
        }
        rcs["recorder"] = rec.stop(signal.SIGINT, 30)
        rcs["router"] = router_p.stop(signal.SIGTERM, 30)
        assert all(rc == 0 for rc in rcs.values()), (rcs, r.stderr())

    log = read_log(full)
    m, s = _states(log, name, "master"), _states(log, name, "slave")
    report: dict[str, float] = {}

    # 1. Relay killed: both sites report the peer gone one watchdog after their last packet, the wave
    # is zero (rx_seq −1) while it is gone, nothing runs away, the master's stored energy only decays.
    for site, st in (("master", m), ("slave", s)):
        t_last, t_gone, gone = _outage(st, marks["relay_kill"])
        report[f"{site}_gone_after_last_packet_ms"] = 1e3 * (t_gone - t_last)
        assert t_gone - t_last < WATCHDOG_S + 0.1, (site, t_last, t_gone)
        assert t_gone - t_last >= WATCHDOG_S - 0.01, (site, t_last, t_gone)
        assert np.all(st["rx"][gone] == -1)
        assert np.max(np.abs(st["q"][gone])) < 1.0
        assert events(log, name, site, "peer gone"), site
        assert any(e["t"] > marks["relay_restart"] for e in events(log, name, site, "peer resumed")), site
    _t_last, _t_gone, gone = _outage(m, marks["relay_kill"])
    stored = m["stored"][gone]
    assert stored[-1] <= stored[0] + 1e-9 and np.all(np.diff(stored) <= 1e-9), "the master only damps"
    print("fault report:", report)

    # 3./4. Master and slave restarts: the other side keeps ticking through, and the rig re-couples.
    starts = events(log, name, "master", "started")
    assert len(starts) == 2 and starts[0]["detail"]["epoch_ns"] == starts[1]["detail"]["epoch_ns"]
    assert starts[1]["detail"]["tick"] > marks["master_kill"] * RATE_HZ  # joined at the current tick
    for site, st, kill in (("slave", s, marks["master_kill"]), ("master", m, marks["slave_kill"])):
        during = (st["t"] > kill) & (st["t"] < kill + 0.4)
        assert during.sum() > 0.5 * 0.4 * RATE_HZ, site  # it kept running while its peer was down
        assert any(e["t"] > kill for e in events(log, name, site, "peer gone")), site
        assert any(e["t"] > kill for e in events(log, name, site, "peer resumed")), site
    for st in (m, s):
        tail = (st["t"] > marks["stop"] - 0.6) & (st["t"] < marks["stop"] - 0.1)
        assert not st["gone"][tail].any() and np.mean(st["rx"][tail] >= 0) > 0.8  # coupled again

    # 6. After each stall, every tick that uses a packet uses a recent one (before: packets up to the
    # stall's length old, replayed fast for a few hundred ms), and the rig couples again.
    for key in ("relay_stall", "slave_stall"):
        for site, st in (("master", m), ("slave", s)):
            after = (st["t"] > marks[key + "_end"]) & (st["t"] < marks[key + "_end"] + 0.9) & (st["rx"] >= 0)
            age_s = (st["seq"][after] - st["rx"][after]) / RATE_HZ
            report[f"{site}_after_{key}_max_age_ms"] = 1e3 * float(age_s.max(initial=0.0))
            assert age_s.max(initial=0.0) <= WATCHDOG_S + 0.03, (key, site, float(age_s.max()))
            assert after.sum() > 0.5 * 0.9 * RATE_HZ, (key, site)  # coupled again
    # The slave skipped the ticks it slept through, and says so at the time it resumed (it said the
    # time of the late tick, a second and a half earlier).
    skips = [e for e in events(log, name, "slave", "skipped ticks") if e["t"] > marks["slave_stall"]]
    assert len(skips) == 1 and abs(skips[0]["t"] - marks["slave_stall_end"]) < 0.3, (skips, marks["slave_stall_end"])
    assert skips[0]["detail"]["count"] > 0.4 * RATE_HZ
    late = {src: events(log, name, src, "stopped")[-1]["detail"]["rx" if src != "channel" else "late"]
            for src in ("channel", "slave")}  # fmt: skip
    assert late["channel"] > 0 and late["slave"]["late"] > 0, late
    print("stall report:", {k: round(v, 1) for k, v in report.items() if "stall" in k}, late)

    # 5. The loss change took effect and is in the log.
    changed = events(log, name, "channel", "settings changed")
    assert len(changed) == 1 and changed[0]["detail"]["request"]["id"] == "f5"
    stats = payloads(log, f"teleop/{name}/channel/stats")
    before = [x for x in stats if x["t"] < marks["change_from"] - 0.2]
    after = [x for x in stats if x["t"] > marks["change"] + 0.3]
    assert before[-1]["model"] == "pulse" and after[-1]["model"] == "bernoulli"
    dropped = after[-1]["dropped"] - after[0]["dropped"]
    decided = dropped + after[-1]["delivered"] - after[0]["delivered"]
    assert 0.15 < dropped / decided < 0.45, (dropped, decided)

    # 2. The killed recorder's file: all but (about) the last second comes back.
    out = subprocess.run(
        [*TELEOP, "recover", str(broken), "-o", str(fixed)], capture_output=True, text=True, timeout=120, check=False
    )
    assert out.returncode == 0 and "truncated" in out.stdout, out.stdout + out.stderr
    got = read_log(fixed)
    last_ns = max(lt for msgs in got.values() for lt, _pt, _m in msgs)
    lost_s = (marks["rec_kill_ns"] - last_ns) / 1e9
    print(f"recover: lost the last {lost_s:.2f} s;", out.stdout.replace("\n", "; "))
    assert lost_s < 1.2, lost_s
    got = read_log(fixed)
    cutoff = marks["rec_kill_ns"] - 1_200_000_000
    for topic in (f"teleop/{name}/master/state", f"teleop/{name}/slave/state"):
        want = {msg["seq"] for lt, _pt, msg in log[topic] if lt < cutoff and lt > log[topic][0][0] + 1e9}
        have = {msg["seq"] for _lt, _pt, msg in got[topic]}
        assert want <= have, (topic, len(want - have))


def test_up_killed_takes_its_rig_with_it(tmp_path: Path) -> None:
    """``teleop up`` SIGKILLed (no chance to stop anyone): every child gets the parent-death signal
    from the kernel, stops cleanly (the recorder finishes its file, with its summary) and exits;
    nothing is orphaned."""
    import psutil
    from mcap.reader import make_reader

    name = rig_name("orphan")
    log = tmp_path / "killed_up.mcap"
    kids: list[psutil.Process] = []

    def gone() -> bool:
        for c in kids:
            try:
                if c.is_running() and c.status() != psutil.STATUS_ZOMBIE:
                    return False
            except psutil.NoSuchProcess:
                pass
        return True

    try:
        with rig(tmp_path) as r:
            up = r.start(
                "up",
                "up",
                "paper_loss2",
                "--no-dashboard",
                "--rig",
                name,
                "--router-listen",
                endpoint(),
                "--log",
                str(log),
            )
            wait_until(lambda: "all processes are up" in up.stderr() or not up.alive(), 90, "the rig to come up")
            assert up.alive(), r.stderr()
            kids = psutil.Process(up.pid).children(recursive=True)
            assert len(kids) >= 5, kids  # router, recorder, relay, slave, master
            wait_for_text(up, "peer ok", 30, "the sites to couple")
            time.sleep(2.0)  # ≈ 2000 ticks: 6 topics at 1 kHz in the log
            up.send_signal(signal.SIGKILL)
            up.wait(10)
            wait_until(gone, 30, "every child of the killed up to exit")
    finally:  # the children are in sessions of their own: if the test failed, end them here, by PID
        for c in kids:
            with contextlib.suppress(psutil.NoSuchProcess):
                c.kill()
    with open(log, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None, "the recorder did not finish its file"
        assert summary.statistics.message_count > 5000


def test_a_full_disk_ends_the_recorder_in_one_line_and_its_file_recovers(tmp_path: Path) -> None:
    """The log's file system fills up while recording: the recorder says so on the bus (a `log write
    failed` event, a last status with the error), ends with one line naming the file and exit 2 (it
    was a double traceback, exit 1), and `teleop recover` rebuilds what was flushed."""
    import os
    import secrets

    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root")
    small = tmp_path / "small"
    small.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(small)], check=False).returncode:
        pytest.skip("cannot mount a tmpfs here")
    name = rig_name("d")
    router = endpoint()
    try:
        with rig(tmp_path) as r:
            router_p = r.start("router", "router", "--listen", router)
            rec = r.start("recorder", "record", "--log", str(small / "x.mcap"), "--rig", name, "--connect", router)
            wait_until(lambda: "recorder" in alive_roles(router, name), 90, "recorder up", 0.5, [router_p, rec])
            conf = zenoh.Config()
            conf.insert_json5("mode", '"client"')
            conf.insert_json5("connect/endpoints", json.dumps([router]))
            conf.insert_json5("scouting/multicast/enabled", "false")
            heard: list[dict[str, Any]] = []
            with zenoh.open(conf) as z:
                z.declare_subscriber(
                    f"teleop/{name}/events", lambda smp: heard.append(json.loads(smp.payload.to_bytes()))
                )
                status: list[dict[str, Any]] = []
                z.declare_subscriber(
                    f"teleop/{name}/recorder/status", lambda smp: status.append(json.loads(smp.payload.to_bytes()))
                )
                t_end = time.monotonic() + 30
                while rec.alive() and time.monotonic() < t_end:  # incompressible: 2 MB/s
                    z.put(f"teleop/{name}/junk", json.dumps({"x": secrets.token_hex(1000)}))
                    time.sleep(0.001)
                rc = rec.wait(30)
                time.sleep(0.5)
            err = [ln for ln in rec.stderr().splitlines() if ln.strip() and not ln.startswith("[recorder] recording")]
            assert rc == 2 and len(err) == 1 and "No space left on device" in err[0], rec.stderr()
            assert "teleop recover" in err[0] and "Traceback" not in rec.stderr()
            failed = [e for e in heard if e["event"] == "log write failed"]
            assert failed and "No space" in failed[0]["detail"]["error"], heard[-3:]
            assert status and status[-1]["writing"] is False and "No space" in status[-1]["error"]
            assert router_p.stop(signal.SIGTERM, 30) == 0
        fixed = tmp_path / "fixed.mcap"
        out = subprocess.run([*TELEOP, "recover", str(small / "x.mcap"), "-o", str(fixed)], capture_output=True,
                             text=True, timeout=120, check=False)  # fmt: skip
        assert out.returncode == 0, out.stdout + out.stderr
        junk = payloads(read_log(fixed), f"teleop/{name}/junk")
        assert len(junk) > 100  # what was flushed before the disk filled
    finally:
        subprocess.run(["umount", "-l", str(small)], check=False)


def test_a_log_file_deleted_or_moved_while_recording_is_said(tmp_path: Path) -> None:
    """The recorder used to report "wrote N messages to PATH", exit 0, when PATH had been deleted (the
    data gone) or replaced while it wrote. Now: a `log file lost` event, the status says so, and it
    ends with one line and exit 2. Both cases at once: two recorders, each of its own rig and in its
    own directory, on one router."""
    router = endpoint()
    cases = ("deleted", "moved or replaced")
    names = {what: rig_name("m") for what in cases}
    dirs = {what: tmp_path / what.split()[0] for what in cases}
    logs = {what: dirs[what] / "x.mcap" for what in cases}
    for d in dirs.values():
        d.mkdir()
    with rig(tmp_path) as r:
        router_p = r.start("router", "router", "--listen", router)
        recs = {}
        for what in cases:
            argv = ["record", "--log", str(logs[what]), "--rig", names[what], "--connect", router]
            recs[what] = r.start(f"recorder_{what.split()[0]}", *argv)
        for what, rec in recs.items():
            up = functools.partial(_alive_on, router, names[what], "recorder")
            wait_until(up, 90, f"recorder up ({what})", 0.5, [router_p, rec])
        logs["deleted"].unlink()
        logs["moved or replaced"].rename(dirs["moved or replaced"] / "moved.mcap")
        logs["moved or replaced"].write_bytes(b"someone else's file")
        for what, rec in recs.items():
            noticed = functools.partial(_said, rec, "log file lost")
            wait_until(noticed, 10, f"the recorder to notice ({what})", 0.2, [rec])
        assert all(rec.stop(signal.SIGINT, 30) == 2 for rec in recs.values())
        assert router_p.stop(signal.SIGTERM, 30) == 0
    for what, rec in recs.items():
        last = rec.stderr().strip().splitlines()[-1]
        assert last.startswith(f"teleop record: error: {logs[what]}: was {what} while recording"), rec.stderr()
    what = "moved or replaced"
    assert logs[what].read_bytes() == b"someone else's file"  # left alone
    moved = read_log(dirs[what] / "moved.mcap")  # the log is whole under its new name, with what it heard
    assert any(e["event"] == "log file lost" for e in payloads(moved, f"teleop/{names[what]}/events")), sorted(moved)


def _alive_on(router: str, name: str, role: str) -> bool:
    return role in alive_roles(router, name)


def _said(proc: Proc, text: str) -> bool:
    return text in proc.stderr()


def test_up_restarts_a_dead_router_and_the_rig_runs_on(tmp_path: Path) -> None:
    """The router only brings processes together: when it dies under `teleop up`, the sites keep
    ticking and coupled (the data path is peer to peer), up starts it again, and a late joiner finds
    the rig through it. Up used to end the whole run ("failed: router")."""
    import psutil

    name = rig_name("r")
    router = endpoint()
    log = tmp_path / "x.mcap"
    with rig(tmp_path) as r:
        up = r.start("up", "up", "paper_loss2", f"--set=run.rate_hz={RATE_HZ}", "--duration", "6", "--no-dashboard",
                     "--rig", name, "--router-listen", router, "--log", str(log))  # fmt: skip
        wait_for_text(up, "all processes are up", 90, "the rig")
        routers = [c for c in psutil.Process(up.pid).children() if "router" in c.cmdline()]
        assert len(routers) == 1
        routers[0].kill()
        wait_for_text(up, "is back", 30, "the router to be back")
        wait_until(lambda: {"master", "slave", "channel", "recorder"} <= alive_roles(router, name), 20,
                   "the rig's tokens through the new router", 0.5, [up])  # fmt: skip
        assert up.wait(60) == 0, up.stderr()
    assert "warning: the router exited with status 137" in up.stderr()
    got = read_log(log)
    for site in ("master", "slave"):
        states = payloads(got, f"teleop/{name}/{site}/state")
        after = [m for m in states if m["t"] > 1.0]
        assert len(after) > 0.9 * (6 - 1) * RATE_HZ, site
        assert not [e for e in events(got, name, site, "peer gone")], site  # coupled throughout


def test_a_slave_without_a_master_says_so_on_the_bus(tmp_path: Path) -> None:
    """A slave waiting for its master said so only on stderr: on the bus a dashboard could not tell
    waiting from hung. It publishes a `waiting for master` event every 3 s; with --quiet, only there
    (its waiting line used to ignore --quiet, "no status lines on stderr"). Both cases at once: a
    slave with and one without --quiet, each of its own rig, on one router."""
    router = endpoint()
    names = {quiet: rig_name("w") for quiet in (False, True)}
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([router]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    heard: dict[bool, list[dict[str, Any]]] = {False: [], True: []}

    def hear(quiet: bool, smp: zenoh.Sample) -> None:
        heard[quiet].append(json.loads(smp.payload.to_bytes()))

    def waited(quiet: bool) -> bool:
        return any(e["event"] == "waiting for master" for e in heard[quiet])

    with rig(tmp_path) as r:
        router_p = r.start("router", "router", "--listen", router)
        wait_until(lambda: "listening" in router_p.stderr() or not router_p.alive(), 60, "the router", 0.2)
        with zenoh.open(conf) as z:
            slaves = {}
            for quiet, name in names.items():
                z.declare_subscriber(f"teleop/{name}/events", functools.partial(hear, quiet))
            for quiet, name in names.items():
                argv = ["slave", "paper_loss2", "--rig", name, "--connect", router, *(["--quiet"] if quiet else [])]
                slaves[quiet] = r.start(f"slave{'_quiet' if quiet else ''}", *argv)
            for quiet, slave in slaves.items():
                wait_until(functools.partial(waited, quiet), 90, f"the event (quiet={quiet})", 0.2, [slave])
        assert all(slave.stop(signal.SIGTERM, 30) == 0 for slave in slaves.values())
        assert router_p.stop(signal.SIGTERM, 30) == 0
        for quiet, slave in slaves.items():
            assert ("waiting for master" in slave.stderr()) is not quiet, slave.stderr()
            if quiet:
                assert slave.stderr().strip() == "", slave.stderr()
    for quiet in (False, True):
        waiting = [e for e in heard[quiet] if e["event"] == "waiting for master"]
        assert waiting[0]["source"] == "slave" and waiting[0]["detail"]["waited_s"] >= 3.0, quiet


def test_a_master_told_to_wait_starts_no_rig_until_those_are_alive(tmp_path: Path) -> None:
    """``teleop master --wait-for channel,slave`` (what ``teleop up`` passes, with the recorder): it
    says what it waits for and takes no epoch while either is missing; then the rig starts and couples."""
    router = endpoint()
    name = rig_name("wf")
    with rig(tmp_path) as r:
        router_p = r.start("router", "router", "--listen", router)
        wait_until(lambda: "listening" in router_p.stderr() or not router_p.alive(), 60, "the router", 0.2)
        master = r.start("master", "master", "paper_loss2", "--rig", name, "--connect", router,
                         "--wait-for", "channel,slave")  # fmt: skip
        wait_for_text(master, "waiting for channel, slave before starting the rig", 60, "the master's waiting line")
        slave = r.start("slave", "slave", "paper_loss2", "--rig", name, "--connect", router)
        wait_for_text(slave, "ready", 60, "the slave")
        time.sleep(2.0)  # the slave alone is alive: still no rig
        assert "epoch_ns" not in master.stderr() and "started" not in slave.stderr(), master.stderr()
        chan = r.start("channel", "channel", "paper_loss2", "--rig", name, "--connect", router)
        wait_for_text(master, "new rig, epoch_ns", 60, "the master's epoch once the relay is alive")
        wait_for_text(master, "peer ok", 60, "the master coupled")
        assert all(p.stop(signal.SIGINT, 30) == 0 for p in (master, slave, chan))


def test_wait_for_takes_only_the_processes_a_master_can_wait_for() -> None:
    proc = subprocess.run([*TELEOP, "master", "paper_loss2", "--wait-for", "slave,dashboard"], capture_output=True,
                          text=True, timeout=60)  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "teleop master: error: argument --wait-for: 'slave,dashboard': not a list of recorder, channel, slave "
        "(see teleop master --help)"
    ], proc.stderr


def _one_ended(procs: list[Proc]) -> bool:
    return any(not p.alive() for p in procs)


def test_two_started_at_the_same_instant_agree_on_one(tmp_path: Path) -> None:
    """Two slaves (or relays) started together: neither had a liveliness token yet when the other
    looked, so both ran and the rig had two. Now each answers on claim/<role> from the moment it
    looks, and the earlier claim keeps the role: exactly one ends (one line, exit 2), the other runs.
    Both roles at once, a pair of slaves and a pair of relays, each pair of its own rig, on one router."""
    router = endpoint()
    names = {role: rig_name("c") for role in ("slave", "channel")}
    with rig(tmp_path) as r:
        router_p = r.start("router", "router", "--listen", router)
        wait_until(lambda: "listening" in router_p.stderr() or not router_p.alive(), 60, "the router", 0.2)
        pairs = {}
        for role, name in names.items():
            argv = [role, "paper_loss2", f"--set=run.rate_hz={RATE_HZ}", "--rig", name, "--connect", router]
            pairs[role] = [r.start(f"{role}{i}", *argv) for i in (1, 2)]
            for p in pairs[role]:  # held in start-up, then let go together: their sessions open within ms
                p.send_signal(signal.SIGSTOP)
        for pair in pairs.values():
            for p in pair:
                p.send_signal(signal.SIGCONT)
        for role, pair in pairs.items():
            wait_until(functools.partial(_one_ended, pair), 90, f"one {role} to give way", 0.2)
        time.sleep(3.0)  # the other one stays
        for role, pair in pairs.items():
            name = names[role]
            (lost,) = [p for p in pair if not p.alive()]
            (kept,) = [p for p in pair if p.alive()]
            assert lost.wait(1) == 2, lost.stderr()
            assert f"rig {name!r} already has a {role}" in lost.stderr().strip().splitlines()[-1], lost.stderr()
            assert "waiting for master" in kept.stderr() or "ready" in kept.stderr(), kept.stderr()
            assert {role} <= alive_roles(router, name)
            assert kept.stop(signal.SIGINT, 30) == 0
        assert router_p.stop(signal.SIGINT, 30) == 0


def test_a_connect_that_nothing_answers_is_said_and_the_link_that_comes_too(tmp_path: Path) -> None:
    """Zenoh retries a --connect that nothing answers for ever, silently: a slave given a wrong router
    address only said "waiting for master", as if the master were missing. Now a process that has no
    link 3 s after its start names the endpoints nothing answers at (also in its waiting line and
    event), and says `linked` once a router appears there; its `no link` event is in the log."""
    name = rig_name("n")
    router, nowhere = endpoint(), endpoint()  # nothing listens at either yet
    log = tmp_path / "run.mcap"
    with rig(tmp_path) as r:
        # A master alone, with a long start delay: it says so before its first tick, not at t = 0.
        alone = r.start("master", "master", "paper_loss2", "--rig", rig_name("a"), "--connect", nowhere,
                        "--start-delay", "30")  # fmt: skip
        slave = r.start("slave", "slave", "paper_loss2", "--rig", name, "--connect", router)
        rec = r.start("recorder", "record", "--log", str(log), "--rig", name, "--connect", router)
        wait_for_text(alone, f"nothing answers at {nowhere}", 25, "the lone master's warning")  # t < 0 still
        assert alone.stop(signal.SIGINT, 30) == 0
        for p in (slave, rec):
            wait_for_text(p, "no Zenoh link", 90, f"{p.name}'s no-link warning")
            assert f"nothing answers at {router}" in p.stderr(), p.stderr()
        wait_for_text(slave, f"no Zenoh link: nothing answers at {router})", 30, "the waiting line's reason")
        assert "linked" not in slave.stderr()
        router_p = r.start("router", "router", "--listen", router)
        for p in (slave, rec):
            wait_for_text(p, "linked: ", 60, f"{p.name} linking up")
        assert "1 router(s)" in slave.stderr().split("linked: ", 1)[1].splitlines()[0]
        time.sleep(4.0)  # the next waiting line (every 3 s) has no reason any more
        last_wait = slave.stderr().rsplit("waiting for master", 1)[1].splitlines()[0]
        assert "nothing answers" not in last_wait, last_wait
        assert slave.stop(signal.SIGINT, 30) == 0  # (it and the recorder had linked up as peers too)
        # The router, now the recorder's only link, stops: said as a lost link, not as a wrong address.
        assert router_p.stop(signal.SIGINT, 30) == 0
        wait_for_text(rec, "lost every Zenoh link", 30, "the recorder's lost-link warning")
        router_p = r.start("router2", "router", "--listen", router)
        wait_until(lambda: rec.stderr().count("linked: ") == 2, 60, "the recorder linking again", 0.2, [rec])
        assert rec.stop(signal.SIGINT, 30) == 0 and router_p.stop(signal.SIGINT, 30) == 0
    got = read_log(log)  # the recorder hears its own events even with no link
    no_link = events(got, name, "recorder", "no link")
    assert [e["detail"]["lost"] for e in no_link] == [False, True], no_link
    assert no_link[0]["detail"]["connect"] == [router] and no_link[0]["detail"]["after_s"] >= 3
    assert no_link[1]["detail"]["for_s"] >= 3
    linked = events(got, name, "recorder", "linked")
    assert len(linked) == 2 and all(e["detail"]["routers"] == 1 for e in linked)


def test_a_diverging_setting_stops_the_sites_in_one_line(tmp_path: Path) -> None:
    """control.b = 3000 at 500 Hz (b·dt/M = 6): the simulated robots' states blow up. The sites used
    to go on publishing NaN states and waves the relay counted as bad, for ever; now each says so on
    the bus (`diverged`) and ends with one line, exit 2, like `teleop sim`."""
    name = rig_name("x")
    router = endpoint()
    ep = {k: endpoint() for k in ("channel", "slave", "master")}
    sets = [f"--set=run.rate_hz={RATE_HZ}", "--set=control.b=3000"]
    with rig(tmp_path) as r:
        router_p = r.start("router", "router", "--listen", router)
        chan = r.start("channel", "channel", "paper_loss2", *sets, "--rig", name, *mesh(ep, "channel", router))
        slave = r.start("slave", "slave", "paper_loss2", *sets, "--rig", name, *mesh(ep, "slave", router))
        wait_until(lambda: {"channel", "slave"} <= alive_roles(router, name), 90, "rig up", 0.5, [chan, slave])
        master = r.start("master", "master", "paper_loss2", *sets, "--rig", name, *mesh(ep, "master", router))
        rcs = {p.name: p.wait(90) for p in (master, slave)}
        assert rcs == {"master": 2, "slave": 2}, r.stderr()
        for p in (master, slave):
            last = p.stderr().strip().splitlines()[-1]
            head = f"teleop {p.name}: error: the {p.name}'s state is "
            assert last.startswith((head + "out of bounds from t = ", head + "not finite from t = ")), last
            assert "Traceback" not in p.stderr()
        assert chan.stop(signal.SIGTERM, 30) == 0 and router_p.stop(signal.SIGTERM, 30) == 0
