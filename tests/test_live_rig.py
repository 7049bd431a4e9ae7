"""The live rig end to end, real processes on loopback: ``teleop up`` agrees with ``teleop sim``, the
relay makes the simulator's per-packet decisions, two rigs on one network do not interfere."""

from __future__ import annotations

import signal
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import psutil
import pytest

from teleop.scenarios import path as scenario_path
from teleop.shared.core.config import load_scenario
from teleop.shared.core.loss import TO_MASTER, TO_SLAVE
from teleop.shared.core.sim import channel_trace
from teleop.shared.log import foxglove as fx
from tests.live_util import (
    DELAYED_UP_DURATION_S,
    DELAYED_UP_SETS,
    Proc,
    Rig,
    UpRun,
    assert_agrees,
    endpoint,
    events,
    payloads,
    read_log,
    rig,
    rig_name,
    seq_gaps,
    sim_agreement,
    wait_for_text,
    wait_until,
)

pytestmark = [pytest.mark.live, pytest.mark.rig]


def _up(r: Rig, proc: str, name: str, log: Path, *extra: str, sets: Sequence[str] = ()) -> Proc:
    """``teleop up paper_loss2 --no-dashboard`` of rig ``name`` into ``log``, with ``--set`` overrides."""
    return r.start(proc, "up", "paper_loss2", "--log", str(log), "--no-dashboard", "--rig", name, *extra,
                   *[f"--set={x}" for x in sets])  # fmt: skip


def _descendants_gone(pid_list: list[int]) -> bool:
    return not [p for p in pid_list if psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE]


def test_up_agrees_with_sim(tmp_path: Path) -> None:
    """6 s of the shipped demo at 1 kHz (its operator's pulse at 1–2 s and its loss window at 2 s within
    it): same trajectories as the simulator, no seq gaps, the relay's factor for every packet is the
    simulator's, nothing dropped (scale mode), clean exit."""
    name = rig_name("up")
    log_path = tmp_path / "live.mcap"
    duration = 6.0
    with rig(tmp_path) as r:
        up = _up(r, "up", name, log_path, "--duration", str(duration))
        wait_until(lambda: len(psutil.Process(up.pid).children()) >= 5 or not up.alive(), 60, "up's children")
        kids = [c.pid for c in psutil.Process(up.pid).children(recursive=True)]
        rc = up.wait(120)
        assert rc == 0, r.stderr()
        wait_until(lambda: _descendants_gone(kids), 10, "every child of up to exit")
    log = read_log(log_path)
    skipped = {e["source"]: 0 for e in events(log, name, event="stopped")}
    for e in events(log, name, event="skipped ticks"):
        skipped[e["source"]] += e["detail"]["count"]
    for site in ("master", "slave"):
        # Every tick published its state: the only gaps are ticks the site skipped (and said so) when
        # it was starved for more than a second; on a quiet machine there are none.
        states = payloads(log, f"teleop/{name}/{site}/state")
        assert states[0]["seq"] == 0, site  # everyone was ticking at t = 0
        assert seq_gaps(states) == skipped[site], site
        # Waves as the recorder heard them (it can lose a few under overload: zenoh drops, never blocks).
        waves = payloads(log, f"teleop/{name}/{site}/wave")
        assert seq_gaps(waves) <= skipped[site] + 0.02 * len(waves), site
    # The relay's last stats are its final totals (inspect reads them; they were 1/1000 short).
    relay_end = events(log, name, "channel", "stopped")[-1]["detail"]
    last_stats = payloads(log, f"teleop/{name}/channel/stats")[-1]
    assert (last_stats["delivered"], last_stats["dropped"]) == (relay_end["delivered"], relay_end["dropped"])
    agreement = sim_agreement(log, name, [], duration)
    print("sim vs live:", agreement, "skipped:", skipped)
    assert_agrees(agreement)
    s = load_scenario(scenario_path("paper_loss2"), [f"run.duration_s={duration}"])
    for topic, direction in (("channel/to_slave", TO_SLAVE), ("channel/to_master", TO_MASTER)):
        tr = channel_trace(s, direction)
        fw = payloads(log, f"teleop/{name}/{topic}")
        seq = np.array([m["seq"] for m in fw])
        seq = seq[seq < tr.factor.shape[0]]
        assert np.array_equal(np.array([m["L"] for m in fw])[: seq.size], tr.factor[seq]), topic
    stats = payloads(log, f"teleop/{name}/channel/stats")
    assert stats[-1]["dropped"] == 0 and stats[-1]["delivered"] > 0.9 * 2 * duration * 1000


def _drop_check(log: dict, name: str, overrides: list[str], duration: float) -> float:
    """The relay dropped exactly the packets the simulator drops; returns the drop fraction."""
    s = load_scenario(scenario_path("paper_loss2"), [*overrides, f"run.duration_s={duration + 2}"])
    dropped = 0
    total = 0
    for src, out, direction in (
        ("master/wave", "channel/to_slave", TO_SLAVE),
        ("slave/wave", "channel/to_master", TO_MASTER),
    ):
        tr = channel_trace(s, direction)
        sent = {m["seq"] for m in payloads(log, f"teleop/{name}/{src}")}
        fwd = {m["seq"] for m in payloads(log, f"teleop/{name}/{out}")}
        # Packets the relay got and decided on (the recorder and the relay both heard the sender).
        decided = sorted(q for q in sent if q < tr.delivered.shape[0])[:-50]
        expect_fwd = {q for q in decided if tr.delivered[q]}
        got_fwd = {q for q in decided if q in fwd}
        # Never forwarded one the simulator drops; the few missing are the recorder's, not decisions.
        assert got_fwd <= expect_fwd, f"{out}: forwarded {len(got_fwd - expect_fwd)} the simulator drops"
        assert len(expect_fwd - got_fwd) <= 0.02 * len(expect_fwd), f"{out}: {len(expect_fwd - got_fwd)} missing"
        dropped += len(decided) - len(expect_fwd)
        total += len(decided)
    return dropped / total


def test_two_rigs_and_drop_decisions(tmp_path: Path) -> None:
    """Rig A (bernoulli drop, 10 %) and rig B (the demo) on one router: each log holds only its rig,
    A drops exactly the simulator's packets, B drops none; B is stopped by SIGINT to ``teleop up``.
    B puts its states at half its rate (``live.state_hz``): every wave, every second state, and its
    recorder counts nothing lost at the stop (``up`` exits 0, not 3)."""
    a, b = rig_name("a"), rig_name("b")
    router = endpoint()
    sets_a = ['channel.loss.model="bernoulli"', 'channel.loss.apply="drop"', "channel.loss.p=0.1", "run.rate_hz=250"]
    sets_b = ["run.rate_hz=250", "slave.q0=[0.25]", "live.state_hz=125"]
    log_a, log_b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    duration = 8.0
    with rig(tmp_path) as r:
        up_a = _up(r, "up_a", a, log_a, "--duration", str(duration), "--router-listen", router, sets=sets_a)
        wait_until(lambda: "router" in up_a.stderr() or not up_a.alive(), 60, "rig A's router")
        up_b = _up(r, "up_b", b, log_b, "--router", router, sets=sets_b)
        # A second `up` of rig A on its router (the same --rig by mistake) is refused before it starts
        # anything; it used to join the running rig with a second master, slave and relay.
        wait_until(lambda: "all processes are up" in up_a.stderr() or not up_a.alive(), 60, "rig A up")
        up_c = _up(r, "up_c", a, tmp_path / "c.mcap", "--router", router, sets=sets_a)
        assert up_c.wait(60) == 2, up_c.stderr()
        assert f"rig {a!r} is already running on {router} (master, slave, channel)" in up_c.stderr(), up_c.stderr()
        assert not (tmp_path / "c.mcap").exists() and "[recorder]" not in up_c.stderr()
        assert up_a.wait(120) == 0, r.stderr()
        wait_until(lambda: "all processes are up" in up_b.stderr() or not up_b.alive(), 60, "rig B up")
        kids = [c.pid for c in psutil.Process(up_b.pid).children(recursive=True)]
        assert up_b.stop(signal.SIGINT, 60) == 0, r.stderr()
        wait_until(lambda: _descendants_gone(kids), 10, "every child of rig B's up to exit")
    la, lb = read_log(log_a), read_log(log_b)
    # Each log holds its own rig's topics, and the Foxglove topics the recorder derives from them.
    derived = {fx.SCENE_TOPIC, fx.TF_TOPIC, fx.TRACKING_TOPIC, fx.LOG_TOPIC}
    assert la and all(t.startswith(f"teleop/{a}/") or t in derived for t in la), sorted(la)
    assert lb and all(t.startswith(f"teleop/{b}/") or t in derived for t in lb), sorted(lb)
    frac = _drop_check(la, a, sets_a, duration)
    assert 0.07 < frac < 0.13, frac
    stats_b = payloads(lb, f"teleop/{b}/channel/stats")
    assert stats_b[-1]["dropped"] == 0
    q_s0 = payloads(lb, f"teleop/{b}/slave/state")[0]
    assert q_s0["seq"] == 0 and q_s0["q"] == [0.25]
    for site in ("master", "slave"):
        state_seqs = [m["seq"] for m in payloads(lb, f"teleop/{b}/{site}/state")]
        assert state_seqs == list(range(0, state_seqs[-1] + 1, 2)), site
        assert seq_gaps(payloads(lb, f"teleop/{b}/{site}/wave")) == 0, site


def test_sim_with_live_rules_predicts_a_hold_window(tmp_path: Path) -> None:
    """Drop mode, ``hold``, a 0.5 s window: the rig's watchdog cuts the held wave off after 50 ms, the
    lockstep simulator holds it through the window. ``teleop sim --live-rules`` follows the rig's
    receivers, so it is the prediction of this run, by far the closer one (on a machine that kept time)."""
    name = rig_name("hold")
    log_path = tmp_path / "hold.mcap"
    duration = 5.0
    sets = ["channel.loss.apply=drop", "channel.on_missing=hold", "channel.loss.rate=0.05", "channel.loss.phase_s=1.5"]
    with rig(tmp_path) as r:
        up = _up(r, "up", name, log_path, "--duration", str(duration), sets=sets)
        assert up.wait(120) == 0, r.stderr()
    log = read_log(log_path)
    for site in ("master", "slave"):  # the watchdog fired in the window and the sites resumed after it
        assert any(1.5 < e["t"] < 2.0 for e in events(log, name, site, "peer gone")), site
        assert any(2.0 <= e["t"] < 2.3 for e in events(log, name, site, "peer resumed")), site
    live = sim_agreement(log, name, sets, duration, live_rules=True)
    lockstep = sim_agreement(log, name, sets, duration)
    print("sim --live-rules vs live:", live, "\nlockstep sim vs live:", lockstep)
    assert_agrees(live)
    for site in ("master", "slave"):
        if live[site]["on_time"] >= 0.95:
            assert live[site]["rms"] < 0.3 * lockstep[site]["rms"], (site, live[site], lockstep[site])
        else:
            print(f"note: {site} kept time at only {live[site]['on_time']:.0%} of its ticks; ratio not checked")


def test_delayed_packets_go_out_on_their_tick(delayed_up_run: UpRun) -> None:
    """A 2 ms delay at 1 kHz: the relay holds each packet and sends it at the start of its release tick
    (the next one: it arrives in the tick after it was made), so each site uses, tick by tick, the
    packet the simulator uses (made 3 ticks before). The relay's loop once slept until its next 10 ms
    housekeeping tick when nothing was held, and a packet that came in meanwhile waited for it: most
    left several ticks late, and the sites used older ones. (The session's shared run, 5 s, also read
    by tests/test_provenance_live.py and tests/test_foxglove.py.)"""
    run = delayed_up_run
    assert "channel.delay_s=0.002" in DELAYED_UP_SETS
    assert run.rc == 0, run.stderr
    log = read_log(run.log)
    agreement = sim_agreement(log, run.name, DELAYED_UP_SETS, DELAYED_UP_DURATION_S)
    print("sim vs live, 2 ms delay:", agreement)
    for site, a in agreement.items():
        assert a["same_packet"] > 0.5, (site, a)  # 0.1–0.3 with the late releases; ≈ 0.99 on a quiet host
    assert_agrees(agreement)


@pytest.mark.parametrize("after", [0.15, 0.4, "router listening"])
def test_ctrl_c_while_up_is_starting_is_a_clean_stop(tmp_path: Path, after: float | str) -> None:
    """SIGINT to ``up`` while it is still importing (0.15 s: no child yet), while its first children
    are (0.4 s), or as soon as its router listens (the other children just spawned, their own signal
    handling not yet in place): every process stops, none reports a failure or a traceback, exit 0,
    and up says whether a log was written."""
    import time

    with rig(tmp_path) as r:
        up = _up(r, "up", rig_name("cc"), tmp_path / "cc.mcap")
        if isinstance(after, str):
            wait_for_text(up, after, 60, f"up's {after!r} line")
        else:
            time.sleep(after)
        kids = [c.pid for c in psutil.Process(up.pid).children(recursive=True)]
        rc = up.stop(signal.SIGINT, 60)
        wait_until(lambda: _descendants_gone(kids), 20, "every child of up to exit")
        err = up.stderr()
    assert rc == 0, err
    assert "failed" not in err and "Traceback" not in err and "all processes are up" not in err, err
    log = tmp_path / "cc.mcap"
    assert ("done; log" in err) == log.exists() and ("no log written" in err) == (not log.exists()), err
