"""The recorder says what it did not write, and a log being written has one writer (real processes
on loopback, real MCAP files read back).

- A recorder starved on purpose (SIGSTOP for longer than its ring holds) counts exactly the messages
  the publishers put that are not in its file, per topic, says so in its end line, status, an event
  and the log's ``recorder`` metadata, and exits 3; ``teleop up`` reports it and exits 3 too.
- A second writer of a live log is refused in one line and the first log stays complete.
- A forged message of the wrong shape is kept apart by the reader: ``inspect`` of the real data is
  unchanged, and it says how many did not match the contract.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.cli_util import teleop_main
from tests.live_util import (
    TELEOP,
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

pytestmark = [pytest.mark.live, pytest.mark.rig]

RATE_HZ = 500
SITE_TOPICS = ("master/state", "slave/state", "master/wave", "slave/wave")


def _start_rig(r: Rig, name: str, router: str, duration_s: float, rec_args: list[str], log: Path) -> dict[str, Any]:
    ep = {role: endpoint() for role in ("recorder", "channel", "slave", "master")}
    procs: dict[str, Any] = {"router": r.start("router", "router", "--listen", router)}
    common = ["--rig", name]
    site = ["paper_loss2", f"--set=run.rate_hz={RATE_HZ}", "--duration", str(duration_s), *common]
    procs["recorder"] = r.start(
        "recorder", "record", "--log", str(log), *rec_args, *common, *mesh(ep, "recorder", router)
    )
    for role in ("channel", "slave"):
        procs[role] = r.start(role, role, *site, *mesh(ep, role, router))
    wait_until(
        lambda: {"recorder", "channel", "slave"} <= alive_roles(router, name), 120, "recorder, relay, slave up", 0.5,
        list(procs.values()),
    )  # fmt: skip
    procs["master"] = r.start("master", "master", *site, *mesh(ep, "master", router))
    wait_for_text(procs["master"], "started", 120, "the master's first tick")
    return procs


def _lost_line(stderr: str) -> dict[str, int]:
    """{topic: lost} from the recorder's end line ``…; LOST M (a: k, b: j)``; {"": M} holds the total."""
    m = re.search(r"; LOST (\d+) \(([^)]*)\)", stderr)
    assert m, stderr[-3000:]
    out = {"": int(m.group(1))}
    for part in m.group(2).split(", "):
        topic, k = part.rsplit(": ", 1)
        out[topic] = int(k)
    return out


def _seq_missing(msgs: list[dict[str, Any]]) -> int:
    seq = np.array([m["seq"] for m in msgs])
    assert np.all(np.diff(seq) > 0), "reordered or duplicated seqs"
    return int(seq[-1] - seq[0] + 1 - seq.size)


def test_a_starved_recorder_reports_exactly_what_it_lost(tmp_path: Path) -> None:
    """SIGSTOP the recorder for 3 s (a 1k ring holds 0.3 s of this rig): the counts it reports per
    topic are exactly the seqs missing from its file, and what the sites put (their `stopped` ticks)
    is what it wrote plus what it says it lost. Before, it said `wrote N messages` and exited 0."""
    name = rig_name("loss")
    router = endpoint()
    log = tmp_path / "starved.mcap"
    with rig(tmp_path) as r:
        p = _start_rig(r, name, router, 7.0, ["--ring", "1000"], log)
        time.sleep(1.0)
        p["recorder"].send_signal(signal.SIGSTOP)
        time.sleep(3.0)
        p["recorder"].send_signal(signal.SIGCONT)
        for role in ("master", "slave", "channel"):
            assert p[role].wait(60) == 0, role
        rc = p["recorder"].stop(signal.SIGINT, 60)
        assert p["router"].stop(signal.SIGTERM, 30) == 0
        err = p["recorder"].stderr()
    assert rc == 3, err[-3000:]
    lost = _lost_line(err)
    data = read_log(log)
    for short in SITE_TOPICS:  # the seqs missing from the file are the ones it says it lost
        msgs = payloads(data, f"teleop/{name}/{short}")
        assert _seq_missing(msgs) == lost.get(short, 0), (short, lost)
    assert sum(lost.get(s, 0) for s in SITE_TOPICS) > 0, lost  # it did starve
    for site in ("master", "slave"):  # every tick a site put is in the file or counted lost
        ticks = events(data, name, site, "stopped")[0]["detail"]["ticks"]
        states = payloads(data, f"teleop/{name}/{site}/state")
        assert states[0]["seq"] == 0
        assert len(states) + lost.get(f"{site}/state", 0) == ticks, (site, ticks, len(states), lost)
    # The log holds the same account, and the status and an event said it while it ran.
    meta = _metadata(log)["recorder"]
    assert int(meta["lost"]) == lost[""] and json.loads(meta["lost_by_topic"]) == {k: v for k, v in lost.items() if k}
    assert any(s.get("lost", 0) > 0 for s in payloads(data, f"teleop/{name}/recorder/status"))
    assert events(data, name, "recorder", "recorder lost messages")
    assert int(meta["written"]) == sum(len(v) for v in data.values())


def test_the_sites_keep_their_session_until_the_recorder_has_their_stopped_event(tmp_path: Path) -> None:
    """The recorder is stopped (SIGSTOP) just before the rig's end: the sites and the relay say
    ``stopped`` but keep their sessions open, asking ``recorder/ack`` (a recorder starved of CPU
    lost their last messages when they closed at once); once it runs again it writes their last
    ticks and ``stopped`` events, they exit 0 and it loses nothing."""
    name = rig_name("ack")
    router = endpoint()
    log = tmp_path / "ack.mcap"
    with rig(tmp_path) as r:
        p = _start_rig(r, name, router, 3.0, [], log)
        time.sleep(2.5)
        p["recorder"].send_signal(signal.SIGSTOP)
        try:
            for role in ("master", "slave", "channel"):
                wait_for_text(p[role], "stopped", 30, f"the {role}'s stopped line")
            time.sleep(1.0)
            waiting = [role for role in ("master", "slave", "channel") if p[role].alive()]
        finally:
            p["recorder"].send_signal(signal.SIGCONT)
        assert waiting == ["master", "slave", "channel"], r.stderr()[-3000:]
        for role in ("master", "slave", "channel"):
            assert p[role].wait(30) == 0, role
        rc = p["recorder"].stop(signal.SIGINT, 60)
        assert p["router"].stop(signal.SIGTERM, 30) == 0
        err = p["recorder"].stderr()
    assert rc == 0, err[-3000:]
    data = read_log(log)
    for source in ("master", "slave", "channel"):
        assert events(data, name, source, "stopped"), source
    for site in ("master", "slave"):
        ticks = events(data, name, site, "stopped")[0]["detail"]["ticks"]
        assert len(payloads(data, f"teleop/{name}/{site}/state")) == ticks, site


def _metadata(path: Path) -> dict[str, dict[str, str]]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}


def _up(r: Rig, name: str, router: str, log: Path, duration_s: float) -> Any:
    up = r.start(
        "up", "up", "paper_loss2", f"--set=run.rate_hz={RATE_HZ}", "--duration", str(duration_s), "--log", str(log),
        "--no-dashboard", "--rig", name, "--router-listen", router, "--rt-priority", "0",
    )  # fmt: skip
    wait_for_text(up, "all processes are up", 150, "teleop up's rig")
    return up


def _ticks_held(data: dict[str, Any], name: str, lost: dict[str, int]) -> None:
    """Every tick each site put is in the log or counted lost, and the log's seqs say the same."""
    for site in ("master", "slave"):
        ticks = events(data, name, site, "stopped")[0]["detail"]["ticks"]
        states = payloads(data, f"teleop/{name}/{site}/state")
        assert states[0]["seq"] == 0 and _seq_missing(states) == lost.get(f"{site}/state", 0)
        assert len(states) + lost.get(f"{site}/state", 0) == ticks, (site, ticks, len(states), lost)


def test_up_lets_a_recorder_that_fell_behind_drain(tmp_path: Path) -> None:
    """The recorder stopped (SIGSTOP) until after the sites have stopped, as a starved one that fell
    seconds behind: the sites wait for its ack (up to 2 s), `up` then stops the recorder, which writes
    what is still arriving before it finishes the file. Every tick is in the log or counted lost, and a
    loss is said by both (exit 3). Before, it took what its ring held at that instant and up said
    `done`, exit 0."""
    name = rig_name("drain")
    router = endpoint()
    log = tmp_path / "behind.mcap"
    with rig(tmp_path) as r:
        up = _up(r, name, router, log, 4.0)
        m = re.search(r"recorder \(pid (\d+)\)", up.stderr())
        assert m, up.stderr()
        rec_pid = int(m.group(1))
        os.kill(rec_pid, signal.SIGSTOP)
        try:
            wait_for_text(up, "[master] t=4.000 stopped", 60, "the sites' stop")
            time.sleep(1.0)  # the sites wait for its ack meanwhile (or, past 2 s, up signals it)
        finally:
            os.kill(rec_pid, signal.SIGCONT)
        rc = up.wait(90)
        err = up.stderr()
    data = read_log(log)
    if all(events(data, name, site, "stopped") for site in ("master", "slave")):  # the end of each site came
        if rc == 3:  # what it could not get is said, exactly
            lost = _lost_line(err)
            assert f"[up] done; log {log}; the recorder LOST {lost['']} messages" in err, err[-2000:]
        else:
            assert rc == 0, err[-3000:]
            lost = {}
        _ticks_held(data, name, lost)
    else:  # the sites' last messages, their `stopped` events too, were dropped on the way: said, not known
        assert rc == 3, err[-3000:]
        assert "went silent with no stopped event" in err.split("[up] done;")[-1], err[-2000:]
        rep = subprocess.run([*TELEOP, "inspect", str(log)], capture_output=True, text=True, timeout=120, check=False)
        assert re.search(r"master/state +incomplete: \d+ of up to \d+ ticks due", rep.stdout), rep.stdout


def test_a_second_writer_of_a_live_log_is_refused_and_the_first_stays_complete(tmp_path: Path) -> None:
    """`teleop up --log F` running, then `teleop record --log F`: the second used to truncate the
    live file (the log was unreadable). Now it is refused in one line naming the file and its
    writer, as are a second `up --log F`, `recover … -o F` and `sim --log F`; the first log is whole."""
    name = rig_name("two")
    router = endpoint()
    log = tmp_path / "live.mcap"
    other = tmp_path / "other.mcap"
    other.write_bytes(b"\x89MCAP0\r\n")
    with rig(tmp_path) as r:
        up = _up(r, name, router, log, 10.0)
        size = log.stat().st_size
        second = [
            [*TELEOP, "record", "--log", str(log), "--connect", router, "--rig", rig_name("x")],
            [*TELEOP, "recover", str(other), "-o", str(log)],
            [*TELEOP, "up", "--log", str(log), "--duration", "1", "--no-dashboard", "--rig", rig_name("y")],
            [*TELEOP, "sim", "paper_loss2", "--duration", "0.1", "--log", str(log)],
        ]
        for argv in second:
            out = subprocess.run(argv, capture_output=True, text=True, timeout=120, check=False)
            assert up.alive(), "the first writer ended before the second was tried"
            lines = out.stderr.strip().splitlines()
            assert out.returncode == 2 and len(lines) == 1, (argv, out.stderr)
            assert str(log) in lines[0] and "is being written by pid" in lines[0], lines
            assert log.stat().st_size >= size  # not truncated
        assert up.wait(90) == 0, up.stderr()[-3000:]
    _ticks_held(read_log(log), name, {})
    rep = subprocess.run([*TELEOP, "inspect", str(log)], capture_output=True, text=True, timeout=120, check=False)
    assert rep.returncode == 0 and "incomplete" not in rep.stdout, rep.stdout + rep.stderr


FORGED = (
    b'{"seq": 7, "t": 0.014, "q": [0.1, 0.2, 0.3], "qd": [0.0], "r": ["x"], "tau": [0.0, 1.0], "f_ext": [0.0],'
    b' "late_us": 0, "rx_age_us": 0, "rx_seq": 6}'
)


def test_a_forged_message_does_not_change_the_analysis(tmp_path: Path) -> None:
    """One `master/state` of the wrong shape put on the open bus during a run: `inspect` used to
    report DIVERGED with a NaN tracking error. Now the reader keeps it apart (it is still in the
    log, as evidence), says so in one line, and the analysis equals that of the log without it."""
    import zenoh
    from mcap.reader import make_reader

    from teleop.shared.log.mcaplog import LogWriter

    name = rig_name("forge")
    router = endpoint()
    log = tmp_path / "forged.mcap"
    with rig(tmp_path) as r:
        up = _up(r, name, router, log, 4.0)
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([router]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        with zenoh.open(conf) as z:
            time.sleep(1.0)
            z.put(f"teleop/{name}/master/state", FORGED)
            time.sleep(0.5)
        assert up.wait(90) == 0, up.stderr()[-3000:]
    clean = tmp_path / "clean.mcap"  # the same log without the forged message
    with open(log, "rb") as f, LogWriter(clean) as w:
        kept = 0
        for _schema, channel, m in make_reader(f).iter_messages():
            if m.data != FORGED:
                w.write(channel.topic, m.data, m.log_time, m.publish_time)
                kept += 1
    assert kept == sum(len(v) for v in read_log(log).values()) - 1  # it is in the log, once

    def inspect(path: Path, *extra: str) -> subprocess.CompletedProcess[str]:
        out = teleop_main("inspect", str(path), *extra)  # in process: the analysis, not the process
        assert out.returncode == 0, out.stderr
        return out

    text = inspect(log).stdout
    assert f"1 messages on teleop/{name}/master/state do not match the contract, ignored" in text, text
    assert "DIVERGED" not in text and "nan" not in text, text
    forged, ref = json.loads(inspect(log, "--json").stdout), json.loads(inspect(clean, "--json").stdout)
    assert forged["rigs"] == ref["rigs"]
    assert forged["rigs"][name]["seq"]["master/wave"]["messages"] > 0
