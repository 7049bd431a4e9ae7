"""The live processes' logic without processes: the relay core against the simulator's channel (same
decisions, same release ticks, same ledger), the receiver rules, runtime settings, operator commands
and the epoch message. Fast and exact; the timing-dependent parts are in the other test_live_* files."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from teleop.channel.node import Settings
from teleop.channel.relay import DIRECTIONS, RelayCore
from teleop.master_site.operator import OperatorInput
from teleop.scenarios import path as scenario_path
from teleop.shared.core.commands import BadCommand, parse_command
from teleop.shared.core.config import apply_overrides, load_raw, load_scenario
from teleop.shared.core.loss import TO_MASTER, TO_SLAVE
from teleop.shared.core.messages import RelayedWave, decode_wave, encode
from teleop.shared.core.sim import simulate
from teleop.shared.runtime.epoch import Epoch, parse_epoch
from teleop.shared.runtime.live_site import Receiver
from teleop.shared.runtime.session import BusSettings
from tests.live_util import claim_together

REPO = Path(__file__).resolve().parent.parent

CASES = {
    "demo (pulse, scale)": [],
    "fejer scale, delay": ["channel.loss.model='fejer'", "channel.delay_s=0.005"],
    "bernoulli drop, jitter fifo": [
        "channel.loss.model='bernoulli'",
        "channel.loss.apply='drop'",
        "channel.loss.p=0.2",
        "channel.jitter_s=0.004",
    ],
    "gilbert-elliott, jitter, reorder": [
        "channel.loss.model='gilbert-elliott'",
        "channel.jitter_s=0.006",
        "channel.reorder=true",
        "channel.delay_s=0.002",
    ],
    "fourier (|L| > 1)": ["channel.loss.model='fourier'", "channel.loss.period_s=1.0", "channel.loss.rate=0.1"],
}


@pytest.mark.parametrize("sets", CASES.values(), ids=CASES.keys())
def test_relay_core_is_the_simulators_channel(sets: list[str]) -> None:
    """Feed the relay the simulator's own packets, one per tick as the sites would: it forwards exactly
    the packets the simulator delivers, with the same factor, at arrive − 1, and its ledger is E_ch."""
    s = load_scenario(scenario_path("paper_loss2"), [*sets, "run.duration_s=3.0"])
    res = simulate(s)
    n = res.t.shape[0]
    core = RelayCore(s.channel, s.run.seed, s.run.rate_hz, s.n_joints, block_s=0.1)
    sent = {TO_SLAVE: res.u_m, TO_MASTER: res.v_s}
    released: dict[int, list[tuple[int, int, float, list[float]]]] = {TO_SLAVE: [], TO_MASTER: []}

    def take(tick: int, out: list[tuple[int, bytes, int]]) -> None:
        for d, payload, _origin in out:
            pkt = decode_wave(payload, s.n_joints, RelayedWave)
            assert pkt is not None
            released[d].append((pkt.seq, tick, pkt.L, pkt.wave))

    for j in range(n):
        take(j, core.due(j))  # the relay's tick: what is due goes out first
        for d in DIRECTIONS:
            take(j, core.receive(d, encode({"seq": j, "t": float(res.t[j]), "wave": sent[d][j].tolist()}), j))
        core.prefetch()
    core.settle()
    for d, tr in ((TO_SLAVE, res.to_slave), (TO_MASTER, res.to_master)):
        want = [(int(k), int(tr.arrive[k] - 1)) for k in np.flatnonzero(tr.delivered) if tr.arrive[k] - 1 < n]
        got = [(k, tick) for k, tick, _f, _w in released[d]]
        assert sorted(got) == sorted(want)
        for k, _tick, f, w in released[d]:
            assert f == tr.factor[k]
            assert w == (tr.factor[k] * sent[d][k]).tolist()
    assert core.delivered == int(res.delivered[-1]) and core.dropped == int(res.dropped[-1])
    assert core.lost == int(res.lost[-1])
    assert core.energy == pytest.approx(float(res.energy[-1]), rel=1e-9, abs=1e-12)
    assert core.generated == pytest.approx(float(res.generated[-1]), rel=1e-9, abs=1e-12)
    if "fourier" in " ".join(sets):
        assert core.generated > 0  # the active form is reported, not hidden
    if not sets:  # the demo: pulse in scale mode, every packet delivered, the L = 0 ones lost
        assert core.dropped == 0 and core.lost > 0


def test_relay_core_rejects_and_counts() -> None:
    s = load_scenario(scenario_path("paper_loss2"))
    core = RelayCore(s.channel, 0, 1000.0, 1)
    good = encode({"seq": 10, "t": 0.01, "wave": [0.5]})
    assert core.receive(TO_SLAVE, good, 10)
    for bad in (
        b"",
        b"{",
        b'{"seq": 11, "t": 0.011, "wave": [NaN]}',
        b'{"seq": 11, "t": 7.0, "wave": [1]}',
        b'{"seq": 99999999, "t": 99999.999, "wave": [1]}',
        b'{"seq": 11, "t": 0.011, "wave": [1, 2]}',
        b'{"seq": 1%s, "t": 0.011, "wave": [1]}' % (b"0" * 400),  # seq * dt would raise OverflowError
        b'{"seq": 11, "t": 0.011, "wave": [1%s]}' % (b"0" * 400),
    ):
        assert core.receive(TO_SLAVE, bad, 11) == []
    assert core.bad == 8
    assert core.receive(TO_SLAVE, good, 11) == [] and core.stale == 1


def _rx(grace: int = 3, hold: bool = False) -> Receiver:
    return Receiver(1, 0.001, grace, hold, watchdog_ms=50.0, max_ahead_ticks=1000)


def _pkt(k: int, w: float = 1.0) -> bytes:
    return encode({"seq": k, "t": k * 0.001, "wave": [w]})


def test_receiver_uses_last_ticks_packet_and_holds_early_ones() -> None:
    rx = _rx()
    ms = 1_000_000
    assert rx.offer(_pkt(4), 5, 5 * ms)
    assert rx.offer(_pkt(5), 5, 5 * ms)  # made at this very tick (the receiver started late): not yet
    seq, t, w, ok = rx.take(5, 5 * ms)
    assert (seq, ok) == (4, True) and t == pytest.approx(0.004) and w.tolist() == [1.0]
    seq, _t, _w, _ok = rx.take(6, 6 * ms)
    assert seq == 5
    assert not rx.offer(_pkt(3), 6, 6 * ms) and rx.counts["stale"] == 1
    huge = b'{"seq": 1%s, "t": 0.0, "wave": [1]}' % (b"0" * 400)  # seq * dt would raise OverflowError
    assert not rx.offer(huge, 6, 6 * ms) and rx.counts["bad"] == 1


def test_receiver_drops_a_packet_that_spent_longer_than_the_watchdog_in_transit() -> None:
    """A packet the relay put more than live.watchdog_ms ago (it waited in a socket while this
    process stalled) is late: dropped, and it neither counts as the peer being back nor blocks the
    fresh packets after it (its seq is not taken as the newest seen)."""
    rx = _rx()
    ms = 1_000_000
    wall = 1_700_000_000_000 * ms
    rx.offer(_pkt(0), 0, 0, wall, wall)
    assert rx.take(60, 60 * ms)[3] is False  # gone: 60 ms without a packet
    assert not rx.offer(_pkt(10), 60, 60 * ms, wall + 10 * ms, wall + 61 * ms)  # in transit 51 ms
    assert rx.counts["late"] == 1 and rx.last_late_ms == pytest.approx(51.0)
    assert rx.take(61, 61 * ms)[3] is False  # still gone
    assert rx.offer(_pkt(11), 61, 61 * ms, wall + 11 * ms, wall + 61 * ms)  # 50 ms: not late
    assert rx.offer(_pkt(60), 62, 62 * ms, wall + 61 * ms, wall + 62 * ms)
    seq, _t, _w, ok = rx.take(62, 62 * ms)
    assert (seq, ok) == (60, True)
    assert rx.offer(_pkt(61), 62, 62 * ms)  # no stamp: no age check
    assert rx.counts == {"received": 4, "bad": 0, "stale": 0, "late": 1}


def test_relay_drops_packets_made_long_before_now_and_held_past_their_time() -> None:
    """The relay stalled (or a site catches up after one): a packet made more than the watchdog
    before the relay's tick is late on arrival, never booked in; a held packet released more than
    that after its time is late too, booked in and never out, so E_ch does not fall."""
    s = load_scenario(scenario_path("paper_loss2"), ["channel.delay_s=0.2"])
    core = RelayCore(s.channel, 0, 1000.0, 1, late_after_s=0.05)

    def pkt(k: int) -> bytes:
        return encode({"seq": k, "t": k / 1000.0, "wave": [1.0]})

    assert core.receive(TO_SLAVE, pkt(100), 151) == [] and core.late == 1 and not core.heap
    core.settle()
    assert core.energy == 0.0  # never entered the channel
    assert core.receive(TO_SLAVE, pkt(101), 151) == [] and core.late == 1 and len(core.heap) == 1  # 50 ticks
    release = core.heap[0].release
    assert release > 151
    assert len(core.due(release + 50)) == 1 and core.delivered == 1  # released 50 ticks late: still sent
    core.receive(TO_SLAVE, pkt(102), 152)
    release = core.heap[0].release
    core.settle()
    energy = core.energy
    assert core.due(release + 51) == [] and core.late == 2 and core.delivered == 1 and not core.heap
    core.settle()
    assert core.energy == energy  # booked in, not out
    plain = RelayCore(s.channel, 0, 1000.0, 1)  # no late_after_s: no age check (the simulator's channel)
    assert plain.receive(TO_SLAVE, pkt(100), 5000) != [] or plain.heap
    assert plain.late == 0


@pytest.mark.parametrize("hold", [False, True])
def test_receiver_grace_then_on_missing_then_watchdog(hold: bool) -> None:
    rx = _rx(grace=3, hold=hold)
    ms = 1_000_000
    rx.offer(_pkt(0, 2.0), 0, 0)
    seqs = [rx.take(k, k * ms)[0] for k in range(1, 8)]
    # new at 1, held through the grace (ticks 2..4), then on_missing
    assert seqs[:4] == [0, 0, 0, 0]
    assert seqs[4:] == ([0, 0, 0] if hold else [-1, -1, -1])
    seq, _t, w, ok = rx.take(60, 60 * ms)  # 60 ms without packets > watchdog 50 ms
    assert (seq, ok, w.tolist()) == (-1, False, [0.0])
    rx.offer(_pkt(60, 3.0), 60, 60 * ms)
    seq, _t, w, ok = rx.take(61, 61 * ms)
    assert (seq, ok, w.tolist()) == (60, True, [3.0])  # resumes by itself


def test_runtime_settings_validated_like_the_file() -> None:
    p = scenario_path("paper_loss2")
    st = Settings(apply_overrides(load_raw(p), []), str(p.parent))
    ok, err, rid = st.change({"model": "fejer", "rate": 0.05, "delay_s": 0.01, "id": "a1"})
    assert (ok, err, rid) == (True, "", "a1")
    assert st.scenario.channel.loss.model == "fejer" and st.scenario.channel.delay_s == 0.01
    for bad, why in (
        ({"rate": 1.5}, "channel.loss.rate: must be in [0, 1)"),
        ({"model": "x"}, "channel.loss.model"),
        ({"delay_s": -1}, "channel.delay_s"),
        ({"terms": 2.5}, "must be an integer"),
        ({"terms": 10000}, "more than the live relay can evaluate in time (at most 500 at this rate"),
        ({"period_s": 1e-300}, "channel.loss.period_s: 1e-300 s is shorter than two ticks"),
        ({"phase_s": 1e308}, "channel.loss.phase_s: must be in [-1e+06, 1e+06]"),
        ({"on_missing": "hold"}, "unknown key"),
        ({}, "nothing to change"),
        ([1], "JSON object"),
    ):
        ok, err, _ = st.change(bad)
        assert not ok and why in err, (bad, err)
    assert st.scenario.channel.loss.model == "fejer" and st.scenario.channel.loss.rate == 0.05  # kept
    msg = st.message(1.0, True, "", None)
    assert msg.loss.rate == 0.05 and msg.delay_s == 0.01
    assert st.change({"jitter_s": -0.0})[0] and str(st.message(1.0, True, "", None).jitter_s) == "0.0"


@pytest.mark.live
def test_the_relay_refuses_at_start_a_loss_form_it_cannot_evaluate_in_time(tmp_path: Path) -> None:
    """A scenario the simulator runs (`terms` up to 10 000) but the live relay would fall behind on:
    one line, exit 2, before anything is opened; at half the rate twice the terms are fine."""
    import subprocess
    import sys

    from teleop.channel.node import LIVE_TERMS_HZ
    from teleop.shared.core.config import ConfigError

    p = scenario_path("forms_fourier")
    Settings(apply_overrides(load_raw(p), ["channel.loss.terms=1000", "run.rate_hz=500"]), str(p.parent))
    with pytest.raises(ConfigError, match="at most 500 at this rate"):
        Settings(apply_overrides(load_raw(p), ["channel.loss.terms=501"]), str(p.parent))
    assert LIVE_TERMS_HZ // 1000 == 500
    res = subprocess.run(
        [sys.executable, "-m", "teleop.cli", "channel", "forms_fourier", "--set", "channel.loss.terms=10000",
         "--listen", "tcp/127.0.0.1:1"],
        capture_output=True, text=True, timeout=60, cwd=REPO, check=False,
    )  # fmt: skip
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.returncode == 2 and len(lines) == 1 and "channel.loss.terms: 10000 terms" in lines[0], res.stderr


def test_operator_commands() -> None:
    s = load_scenario(scenario_path("paper_loss2"))
    op = OperatorInput(replace(s.operator, kind="none"), s.base_dir, 1, 0.001)
    op.apply(parse_command(b'{"kind": "pulse", "amplitude": [2.0], "width_s": 0.5}', 1), 1.0)
    assert op.force(1100, 1.1).tolist() == [2.0] and op.force(1600, 1.6).tolist() == [0.0]
    op.apply(parse_command(b'{"kind": "handle", "target": [1.0], "active": true}', 1), 2.0)
    f = op.force(2000, 2.0, np.array([0.5]), np.array([0.1]))
    assert f.tolist() == [pytest.approx(20.0 * 0.5 - 2.0 * 0.1)]
    op.apply(parse_command(b'{"kind": "handle", "active": false}', 1), 2.1)
    assert op.force(2100, 2.1).tolist() == [0.0]
    for bad in (
        b"x",
        b"[]",
        b'{"kind": "boom"}',
        b'{"kind": "pulse", "amplitude": [1, 2]}',
        b'{"kind": "pulse", "width_s": -1}',
        b'{"kind": "handle", "target": [1e999]}',
        b'{"kind": "pulse", "width_s": 1%s}' % (b"0" * 400),  # float() of it raises OverflowError
        b'{"kind": "pulse", "amplitude": [1%s]}' % (b"0" * 400),
        b'{"kind": "handle", "target": -1%s}' % (b"0" * 400),
    ):
        with pytest.raises(BadCommand):
            parse_command(bad, 1)
    # The scripted part is the simulator's F_h on the same grid.
    op2 = OperatorInput(s.operator, s.base_dir, 1, s.run.dt_s)
    res = simulate(replace(s, run=replace(s.run, duration_s=2.5)))
    assert all(op2.force(k, k * s.run.dt_s)[0] == res.f_h[k, 0] for k in range(0, 2500, 7))


def test_epoch_message() -> None:
    e = Epoch(1_700_000_000_000_000_000, 1000.0, 1)
    assert parse_epoch(e.to_bytes()) == e
    for bad in (
        b"",
        b"{}",
        b'{"epoch_ns": "1", "rate_hz": 1000, "n_joints": 1}',
        b'{"epoch_ns": 1, "rate_hz": -1, "n_joints": 1}',
        b'{"epoch_ns": 1, "rate_hz": 1000, "n_joints": 0}',
        b'{"epoch_ns": true, "rate_hz": 1000, "n_joints": 1}',
        b'{"epoch_ns": 1, "rate_hz": 1%s, "n_joints": 1}' % (b"0" * 400),
        b'{"epoch_ns": 1, "rate_hz": 1000, "n_joints": 17}',
    ):
        assert parse_epoch(bad) is None
    assert not Epoch(5, 1000.0, 1).plausible() and Epoch(e.epoch_ns, 1000.0, 1).plausible(e.epoch_ns + 10**9)


def test_stop_flag_signals() -> None:
    """SIGTERM stops; a second one exits at once; the parent-death signal (which the kernel may
    repeat) and SIGHUP only ever stop; an ignored SIGHUP (nohup) stays ignored; ``wait`` wakes on the
    signal instead of sleeping its timeout out."""
    import os
    import signal
    import threading
    import time

    from teleop.cli.main import PARENT_DEATH_SIGNAL
    from teleop.shared.runtime.signals import StopFlag

    sigs = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, PARENT_DEATH_SIGNAL)
    saved = {s: signal.getsignal(s) for s in sigs}
    try:
        for repeated in (PARENT_DEATH_SIGNAL, signal.SIGHUP):
            stop = StopFlag()
            assert not stop and not stop.wait(0.01)
            for _ in range(3):
                os.kill(os.getpid(), repeated)
            assert stop and stop.signal == repeated
            with pytest.raises(SystemExit):
                os.kill(os.getpid(), signal.SIGTERM)  # stopping already: a second SIGINT/SIGTERM exits

        signal.signal(signal.SIGHUP, signal.SIG_IGN)  # as under nohup
        stop = StopFlag()
        assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
        os.kill(os.getpid(), signal.SIGHUP)
        assert not stop

        threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGTERM)).start()
        t0 = time.monotonic()
        assert stop.wait(30.0)
        assert time.monotonic() - t0 < 25.0 and stop.signal == signal.SIGTERM
        stop2 = StopFlag()
        threading.Timer(0.1, stop2.set).start()  # set() from another thread wakes it too
        assert stop2.wait(30.0)
        assert not StopFlag().wait(0.12)  # and without a signal it sleeps its time out
    finally:
        for s, h in saved.items():
            signal.signal(s, h)


@pytest.mark.live
def test_master_joins_the_epoch_most_processes_follow() -> None:
    """Three real sessions serve the rig's epoch, two of them A and one B (a process left over from an
    earlier run): a master that starts takes A. Each answer counts (without NONE consolidation, Zenoh
    hands the asker one of them, and the vote sees a single epoch)."""
    import threading
    import time

    from teleop.shared.runtime.bus import Bus
    from teleop.shared.runtime.epoch import EpochService, resolve_master_epoch
    from teleop.shared.runtime.ports import free_port

    now = time.time_ns()
    a, b = Epoch(now - 10**9, 1000.0, 1), Epoch(now - 2 * 10**9, 1000.0, 1)
    hub = f"tcp/127.0.0.1:{free_port()}"

    def bus(role: str, listen: list[str], connect: list[str]) -> Bus:
        return Bus(BusSettings(rig="vote", mode="peer", connect=tuple(connect), listen=tuple(listen)), role)

    buses = [bus("hub", [hub], [])] + [bus(f"p{i}", [], [hub]) for i in range(3)]
    services = [EpochService(x, e, announce=False) for x, e in zip(buses[:3], (a, a, b), strict=True)]
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            for sv in services:
                sv.poll()
            time.sleep(0.002)

    th = threading.Thread(target=serve)
    th.start()
    try:
        time.sleep(1.0)  # let the queryables reach the asker
        picks = [resolve_master_epoch(buses[3], 1000.0, 1, 1.0, query_timeout_s=1.0) for _ in range(3)]
    finally:
        stop.set()
        th.join(5)
        for x in buses:
            x.close()
    assert all(p == (a, True) for p in picks), picks


def test_reset_keeps_the_energy_of_packets_in_flight() -> None:
    """An operator reset with 100 ms of packets held (lossless channel): once they are out, E_ch is 0
    again (a lossless channel stores nothing), not minus their energy."""
    s = load_scenario(scenario_path("paper_loss2"), ["channel.delay_s=0.1", "channel.loss.model='none'"])
    core = RelayCore(s.channel, 0, 1000.0, 1)
    for k in range(200):
        core.due(k)
        core.receive(TO_SLAVE, encode({"seq": k, "t": k / 1000, "wave": [1.0]}), k)
        core.prefetch()
    assert len(core.heap) >= 99
    core.reset_ledger()
    assert core.energy == pytest.approx(len(core.heap) * 0.5e-3)  # dt·|w|²/2 each
    for k in range(200, 400):
        core.due(k)
    core.settle()
    assert not core.heap and core.energy == pytest.approx(0.0, abs=1e-12) and core.generated == 0.0


def test_precomputed_decisions_are_the_lazy_ones() -> None:
    """A relay that prepares its decisions before the first packet (joining a running rig) and
    precomputes them for a settings change forwards exactly what one computing them on demand does,
    for a Gilbert–Elliott chain (stateful) as for a periodic form."""
    s = load_scenario(scenario_path("paper_loss2"))
    ge = replace(s.channel.loss, model="gilbert-elliott", apply="drop", p_gb=0.05, p_bg=0.3, loss_bad=0.9)
    fejer = replace(s.channel.loss, model="fejer", rate=0.1)
    outs = []
    for eager in (False, True):
        core = RelayCore(replace(s.channel, loss=ge), 3, 1000.0, 1)
        if eager:
            core.prepare(50_000)
        got = []
        for k in range(50_000, 51_500):
            if k == 50_700:  # a change at run time, to a periodic form
                ch = replace(s.channel, loss=fejer)
                core.reconfigure(ch, core.precompute(ch) if eager else None)
            for d in (TO_SLAVE, TO_MASTER):
                got += core.receive(d, encode({"seq": k, "t": k / 1000, "wave": [1.0]}), k)
            if k % 10 == 0:
                core.prefetch()
        outs.append(got)
    assert outs[0] == outs[1] and len(outs[0]) > 1000


def test_blocks_computed_off_the_lock_are_the_same() -> None:
    """The relay computes a periodic form's next block without holding the callbacks' lock; what it
    forwards is what it forwards computing them under the lock."""
    import threading

    s = load_scenario(scenario_path("paper_loss2"), ["channel.loss.model='fejer'", "channel.loss.terms=400"])
    outs = []
    for lock in (None, threading.Lock()):
        core = RelayCore(s.channel, 3, 1000.0, 1)
        got = []
        for k in range(0, 2000):
            got += core.receive(TO_SLAVE, encode({"seq": k, "t": k / 1000, "wave": [1.0]}), k)
            if k % 10 == 0:
                core.prefetch(lock)
        outs.append(got)
    assert outs[0] == outs[1] and len(outs[0]) == 2000


def test_an_old_packet_does_not_move_the_gilbert_elliott_chain() -> None:
    """A packet behind every block of decisions (a site far behind when the relay joined) is decided
    on its own, and the chain the blocks continue from stays the simulator's."""
    s = load_scenario(scenario_path("paper_loss2"))
    # p_gb = p_bg: no draw sets the state, so two chains never merge (with p_gb < p_bg they do within
    # a few steps, and a moved chain would hide).
    ge = replace(s.channel, loss=replace(s.channel.loss, model="gilbert-elliott", apply="drop", p_gb=0.1, p_bg=0.1))
    for seed in range(6):  # the moved chain differs in state for about half of them
        _check_old_packet(ge, seed)


def _check_old_packet(ge: Any, seed: int) -> None:
    outs = []
    for with_old in (False, True):
        core = RelayCore(ge, seed, 1000.0, 1)
        core.prepare(10_000)  # decisions from seq 9900 on
        if with_old:
            core.receive(TO_MASTER, encode({"seq": 5_000, "t": 5.0, "wave": [1.0]}), 10_000)
        got = []
        for k in range(10_000, 11_000):
            got += core.receive(TO_MASTER, encode({"seq": k, "t": k / 1000, "wave": [1.0]}), k)
            if k % 10 == 0:
                core.prefetch()
        outs.append(got)
    assert outs[0] == outs[1] and 300 < len(outs[0]) < 1000  # about half the packets dropped


def test_free_ports_are_never_handed_out_twice() -> None:
    """Ports chosen for processes that have not started yet are still free: the next pick must not
    return one of them again (two listeners on one port; 300 picks from 12000 collide ~98 % of runs)."""
    from teleop.shared.runtime.ports import _ephemeral_low, free_port

    ports = [free_port() for _ in range(300)]
    assert len(set(ports)) == len(ports)
    assert all(1024 <= p < _ephemeral_low() for p in ports)


def test_a_status_line_is_one_write(monkeypatch: pytest.MonkeyPatch) -> None:
    """The children of ``up`` share one stderr: a line written in two pieces (print writes the text,
    then its newline) could be split by another process's line."""
    import io
    import sys

    from teleop.shared.runtime.events import say

    writes: list[str] = []

    class Spy(io.StringIO):
        def write(self, s: str) -> int:
            writes.append(s)
            return len(s)

    monkeypatch.setattr(sys, "stderr", Spy())
    say("master", "peer ok")
    assert writes == ["[master] peer ok\n"]


@pytest.mark.live
def test_a_status_line_whose_reader_is_gone_does_not_end_the_process(tmp_path: Path) -> None:
    """`teleop up … | head`: once the reader of stderr exits, every status line meets EPIPE. It once
    killed the control loops at their next event and the recorder before it wrote anything."""
    import subprocess
    import sys

    done = tmp_path / "done"
    code = (
        "import sys, time\n"
        "from teleop.shared.runtime.events import say\n"
        "say('slave', 'first')\n"
        "time.sleep(1.0)\n"  # the reader is gone by now
        "for i in range(2000):\n"
        "    say('slave', f'peer gone {i}')\n"
        f"open({str(done)!r}, 'w').write('ok')\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE, cwd=REPO, start_new_session=True)
    assert proc.stderr is not None
    assert proc.stderr.readline() == b"[slave] first\n"
    proc.stderr.close()
    try:
        rc = proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc == 0 and done.read_text() == "ok"


def test_a_process_joining_past_its_duration_says_so() -> None:
    """It ran 0 ticks and exited 0, as if it had run (a second `up` joining a rig past its --duration)."""
    from teleop.shared.core.errors import UserError
    from teleop.shared.runtime.epoch import check_not_past

    check_not_past(None, 100.0, "demo")
    check_not_past(5.0, 4.999, "demo")
    with pytest.raises(UserError, match=r"rig 'demo' is at t = 5.000 s, past --duration 5: there is nothing to run"):
        check_not_past(5.0, 5.0, "demo")


@pytest.mark.live
@pytest.mark.parametrize("hostile", [False, True])
def test_two_claims_at_the_same_instant_leave_exactly_one(hostile: bool) -> None:
    """Two masters whose sessions open together (real Zenoh sessions, linked on loopback): neither has
    a liveliness token while the other looks, so both used to pass the check and the rig had two
    masters. Their claims on claim/master decide: the earlier (start_ns, zid) keeps the role, the
    other is refused in one line; a third, later one is refused too. ``hostile``: a third session
    answers every claim query late, with a later claim and with garbage (``1e999`` is a float, inf):
    with Zenoh's default consolidation its reply hid the real one and both masters ran, and the inf
    ended them with a traceback."""
    import argparse
    import json
    import time

    import zenoh

    from teleop.shared.core.errors import UserError
    from teleop.shared.runtime.bus import Bus
    from teleop.shared.runtime.ports import free_port

    ep = f"tcp/127.0.0.1:{free_port()}"
    spoiler = None
    if hostile:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/endpoints", json.dumps([ep]))
        spoiler = zenoh.open(conf)

        def spoil(q: zenoh.Query) -> None:
            time.sleep(0.05)  # after the real claims: the one Zenoh would have kept
            for body in (b'{"start_ns": 1e999, "zid": "x"}', b'{"start_ns": 9000000000000000000, "zid": "z"}'):
                q.reply(q.key_expr, body)
            q.drop()

        spoiler.declare_queryable("teleop/claimtest/claim/master", spoil)

    def args(**kw: Any) -> argparse.Namespace:
        return argparse.Namespace(rig="claimtest", mode="peer", zenoh_config=None, **kw)

    buses = [
        Bus(BusSettings.of(args(listen=[ep], connect=[])), "master"),
        Bus(BusSettings.of(args(listen=[], connect=[ep])), "master"),
    ]
    try:
        outcome = claim_together(buses)
        assert "no answer" not in outcome, outcome
        kept = [i for i, o in enumerate(outcome) if o == "kept"]
        assert len(kept) == 1, outcome
        (lost,) = [o for o in outcome if o != "kept"]
        assert "rig 'claimtest' already has a master" in lost and "\n" not in lost
        late = Bus(BusSettings.of(args(listen=[], connect=[ep])), "master")
        buses.append(late)
        with pytest.raises(UserError, match="already has a master"):
            late.claim_role()
        # Once its token is declared the winner's claim goes: it answered queries on Zenoh's thread
        # (a query flood cost the loop), and the token refuses newcomers from then on.
        winner = buses[kept[0]]
        zid = str(winner.session.info.zid())

        def winner_claims() -> int:
            replies = late.session.get("teleop/claimtest/claim/master", timeout=0.5,
                                       consolidation=zenoh.ConsolidationMode.NONE)  # fmt: skip
            return sum(1 for r in replies if r.ok is not None and zid.encode() in r.ok.payload.to_bytes())

        # `late` may have been refused by the loser's claim (earlier than its own) before its session
        # had a link to the winner or had its declarations: wait for the winner's claim to reach it.
        deadline = time.monotonic() + 10
        while winner_claims() != 1 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert winner_claims() == 1
        winner.alive()
        deadline = time.monotonic() + 5
        while winner_claims() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert winner_claims() == 0 and late.running("master")
    finally:
        for b in buses:
            b.close()
        if spoiler is not None:
            spoiler.close()


@pytest.mark.live
def test_claims_made_after_the_discovery_second_still_leave_exactly_one() -> None:
    """Three masters whose sessions are linked and past their first second (a process held between
    opening its session and claiming: a loaded host) claim together. Each used to look only until
    DISCOVERY_S after its open, so once, at once after declaring its claim, before the others' claims
    had reached it: two or three of them kept the role (in about 3 rounds of 4). Now each looks for
    CLAIM_LOOK_S after its claim too. Three rigs of three, each in its own mesh, one after the other."""
    import argparse
    import time

    from teleop.shared.runtime.bus import DISCOVERY_S, Bus
    from teleop.shared.runtime.ports import free_port

    groups: list[list[Bus]] = []

    try:
        for g in range(3):
            eps = [f"tcp/127.0.0.1:{free_port()}" for _ in range(3)]
            groups.append([])
            for i in range(3):
                ns = argparse.Namespace(rig=f"late{g}", mode="peer", zenoh_config=None, listen=[eps[i]],
                                        connect=eps[:i])  # fmt: skip
                groups[-1].append(Bus(BusSettings.of(ns), "master"))
        buses = [b for group in groups for b in group]
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not all(len(list(b.session.info.peers_zid())) == 2 for b in buses):
            time.sleep(0.05)
        assert all(len(list(b.session.info.peers_zid())) == 2 for b in buses), "the meshes did not form"
        time.sleep(max(0.0, max(b.opened_at for b in buses) + DISCOVERY_S + 0.1 - time.monotonic()))
        for g, group in enumerate(groups):  # one rig after the other: three threads, not nine, at once
            got = claim_together(group)
            assert got.count("kept") == 1, (g, got)
            assert all(f"rig 'late{g}' already has a master" in o for o in got if o != "kept"), (g, got)
    finally:
        for group in groups:
            for b in group:
                b.close()


def test_the_endpoints_a_configuration_connects_to_are_its_modes() -> None:
    """``connect/endpoints`` may hold one list per mode: the link watch names only the current
    mode's (a peer given only a client's list connects to nothing, and must not warn about it)."""
    import json

    import zenoh

    from teleop.shared.runtime.session import connect_endpoints

    def conf(mode: str, endpoints: Any) -> zenoh.Config:
        c = zenoh.Config()
        c.insert_json5("mode", json.dumps(mode))
        c.insert_json5("connect/endpoints", json.dumps(endpoints))
        return c

    per_mode = {"router": ["tcp/127.0.0.1:7447"], "peer": [], "client": ["tcp/127.0.0.1:7448"]}
    assert connect_endpoints(conf("peer", per_mode)) == []
    assert connect_endpoints(conf("client", per_mode)) == ["tcp/127.0.0.1:7448"]
    assert connect_endpoints(conf("peer", ["tcp/127.0.0.1:7449"])) == ["tcp/127.0.0.1:7449"]
    assert connect_endpoints(zenoh.Config()) == []


@pytest.mark.live
def test_a_stopping_process_waits_for_the_recorders_ack_only_while_a_recorder_is_there() -> None:
    """``wait_for_recorder``: no recorder on the bus, it returns at once; a recorder that names the
    source, as soon as it answers; one that answers without it (or not at all), after the limit."""
    import threading
    import time

    from teleop.shared.runtime.bus import Bus
    from teleop.shared.runtime.ports import free_port
    from teleop.shared.runtime.recorder_ack import KEY, ack_payload, acked, wait_for_recorder

    hub = f"tcp/127.0.0.1:{free_port()}"
    site = Bus(BusSettings(rig="ack", mode="peer", connect=(), listen=(hub,)), "master")
    rec = Bus(BusSettings(rig="ack", mode="peer", connect=(hub,), listen=()), "recorder")
    try:
        t0 = time.monotonic()
        assert not wait_for_recorder(site, 5.0) and time.monotonic() - t0 < 4.0  # not the limit
        q = rec.queryable(KEY)
        written: set[str] = {"slave"}
        stop = threading.Event()

        def serve() -> None:
            while not stop.is_set():
                q.serve(lambda _: ack_payload(written))
                time.sleep(0.005)

        server = threading.Thread(target=serve)
        server.start()
        try:
            time.sleep(0.5)  # the queryable known to the site's session
            t0 = time.monotonic()
            assert not wait_for_recorder(site, 0.6)  # answered, but not with "master"
            assert time.monotonic() - t0 >= 0.55
            written.add("master")
            t0 = time.monotonic()
            assert wait_for_recorder(site, 5.0) and time.monotonic() - t0 < 4.0
        finally:
            stop.set()
            server.join()
    finally:
        rec.close()
        site.close()
    assert acked(ack_payload(["master", "channel"]), "channel") and not acked(b"garbage", "master")
    assert not acked(b'{"stopped": "master"}', "master") and not acked(b"[1]", "master")
