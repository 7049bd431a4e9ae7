"""The dashboard's pure part (teleop.dashboard.model, teleop.dashboard.scene.spring_points): the ghost against the
offline simulator, the loss level, the rolling buffers, the arm's kinematics against teleop.shared.core.robots."""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from teleop.dashboard.model import ImpliedMaster, Percentile, RigInfo, Trace, loss_level, slave_received_wave
from teleop.dashboard.scene import spring_points
from teleop.shared.core import robots
from teleop.shared.core.config import RobotCfg, Scenario
from teleop.shared.core.sim import SimResult, simulate

BASE = """
[run]
duration_s = 12.0
rate_hz = 1000
[robot]
model = "mass"
[master]
q0 = [0.0]
[slave]
q0 = [0.5]
[control]
b = 1.2
lam = 1.0
[operator]
kind = "sine"
amplitude = 1.0
frequency_hz = 0.4
[environment]
kind = "msd"
damping = 1.0
stiffness = 2.0
"""


def ghost_error(res: SimResult, info: RigInfo, window: tuple[float, float] | None = None) -> float:
    """max |q* − q_m| over the run (or a time window), feeding the packets the slave received."""
    g = ImpliedMaster(info)
    g.reset(res.q_m[0])
    tr = res.to_slave
    err = []
    for k in range(len(res.t)):
        if tr.delivered[k]:
            g.feed(float(res.t[k]), tr.factor[k] * res.u_m[k])
        else:
            g.advance_to(float(res.t[k]))
        t = float(res.t[k])
        if window is None or window[0] <= t < window[1]:
            err.append(abs(float(g.q[0] - res.q_m[k, 0])))
    return max(err)


def test_ghost_is_the_master_without_loss(load_toml: Callable[..., Scenario]) -> None:
    """No loss, no delay: the implied position follows q_m to O(dt); with the wrong b it does not."""
    s = load_toml(BASE)
    res = simulate(s)
    info = RigInfo.from_scenario(s)
    amplitude = float(np.ptp(res.q_m))
    assert amplitude > 0.3
    assert ghost_error(res, info) < 1e-3 * amplitude
    assert ghost_error(res, replace(info, b=4 * info.b)) > 0.1 * amplitude  # the check can fail


def test_ghost_departs_from_the_master_in_a_loss_window(load_toml: Callable[..., Scenario]) -> None:
    """Pulse loss (u_s = 0 for α = 0.5 s every 5 s): the slave's picture of the master falls behind in
    the window, while before the first window it is exact."""
    s = load_toml(BASE + '[channel.loss]\nmodel = "pulse"\nperiod_s = 5.0\nrate = 0.1\nphase_s = 3.0\n')
    res = simulate(s)
    info = RigInfo.from_scenario(s)
    amplitude = float(np.ptp(res.q_m))
    assert ghost_error(res, info, (0.0, 3.0)) < 1e-3 * amplitude
    assert ghost_error(res, info, (3.0, 3.5)) > 0.02 * amplitude


ARM = """
[run]
duration_s = 3.0
rate_hz = 1000
[robot]
model = "planar2r"
l1 = 1.0
l2 = 0.7
m1 = 1.5
m2 = 0.8
gravity = 9.81
[master]
q0 = [0.4, 0.8]
[slave]
q0 = [0.2, 1.1]
[control]
b = 2.0
lam = 1.5
k_s = 3.0
[operator]
kind = "sine"
amplitude = [2.0, 1.0]
frequency_hz = 0.5
[environment]
kind = "wall"
position = [1.2, 0.0]
stiffness = 100.0
damping = 2.0
[channel]
delay_s = 0.02
[channel.loss]
model = "fourier"
period_s = 1.0
rate = 0.1
"""


@pytest.mark.parametrize("text", [BASE, ARM], ids=["mass", "planar2r"])
def test_received_wave_is_recovered_from_the_slave_state(load_toml: Callable[..., Scenario], text: str) -> None:
    """u_s from (q, q̇, r, τ) of slave/state is the wave the slave used, for the arm with gravity,
    K_s ≠ b, a delay and |L| > 1 too; a wrong K_s breaks it."""
    s = load_toml(text)
    res = simulate(s)
    info = RigInfo.from_scenario(s)
    got = np.array(
        [
            slave_received_wave(
                info, res.q_s[k].tolist(), res.qd_s[k].tolist(), res.r_s[k].tolist(), res.tau_s[k].tolist()
            )
            for k in range(0, len(res.t), 7)
        ]
    )
    want = res.u_s[::7]
    assert np.abs(want).max() > 0.1
    assert np.allclose(got, want, atol=1e-9 * (1 + np.abs(want).max()))
    wrong = replace(info, k_s=2 * info.k_s)
    bad = slave_received_wave(
        wrong, res.q_s[500].tolist(), res.qd_s[500].tolist(), res.r_s[500].tolist(), res.tau_s[500].tolist()
    )
    assert not np.allclose(bad, res.u_s[500], atol=1e-3)


def test_ghost_from_the_slave_state_is_the_master_one_tick_late(load_toml: Callable[..., Scenario]) -> None:
    """Fed per slave state (what the dashboard does when it has the scenario): the wave used at tick k
    was made at k − 1, so q*(t_k) is q_m(t_{k−1}) to O(dt)."""
    s = load_toml(BASE)
    res = simulate(s)
    info = RigInfo.from_scenario(s)
    g = ImpliedMaster(info)
    g.reset(res.q_m[0])
    err = []
    for k in range(len(res.t)):
        g.feed(
            float(res.t[k]),
            slave_received_wave(
                info, res.q_s[k].tolist(), res.qd_s[k].tolist(), res.r_s[k].tolist(), res.tau_s[k].tolist()
            ),
        )
        if k > 0:
            err.append(abs(float(g.q[0] - res.q_m[k - 1, 0])))
    assert max(err) < 1e-3 * float(np.ptp(res.q_m))


def test_ghost_fills_gaps_like_the_slave() -> None:
    """Dropped packets: ``zero`` uses r* = 0 after one tick, ``hold`` keeps the last r*."""
    info = RigInfo(b=2.0, lam=0.0, rate_hz=100.0)
    u = [1.0]  # r* = √(2/b)·u = 1
    for policy, expected in (("zero", 0.01), ("hold", 0.10)):
        g = ImpliedMaster(replace(info, on_missing=policy))
        g.reset([0.0])
        g.feed(0.0, u)
        g.feed(0.10, [0.0])  # nine packets lost in between
        assert g.q[0] == pytest.approx(expected), policy


def test_ghost_restarts_when_rig_time_goes_back() -> None:
    g = ImpliedMaster(RigInfo())
    g.reset([0.0])
    g.feed(50.0, [1.0])
    g.feed(50.5, [1.0])
    q_before = float(g.q[0])
    g.feed(0.1, [1.0])  # a new run
    assert g.t == 0.1 and float(g.q[0]) == q_before  # no integration across the restart


@given(st.floats(-math.pi, math.pi), st.floats(-math.pi, math.pi))
def test_arm_kinematics_match_the_robot_model(q1: float, q2: float) -> None:
    info = RigInfo.guess(2)
    _elbow, tip = info.elbow_and_tip(np.array([q1, q2]))
    p = robots.params(RobotCfg(model="planar2r"))
    x = robots.forward(p, np.array([q1, q2]))
    assert tip == pytest.approx((float(x[0]), float(x[1])), abs=1e-12)


def test_loss_level() -> None:
    assert loss_level(100, 0, 1.0, 1.0) == 0.0
    assert loss_level(75, 25, 1.0, 1.0) == pytest.approx(0.25)  # drop mode: fraction dropped
    assert loss_level(100, 0, 0.0, 1.0) == 1.0  # scale mode, a pulse window towards the slave
    assert loss_level(100, 0, 1.13, 0.9) == pytest.approx(0.1)  # Gibbs overshoot is not loss
    assert loss_level(100, 0, -0.4, 1.0) == 1.0  # the paper's series flips the sign: nothing passes
    assert loss_level(0, 0, 1.0, 1.0) == 0.0  # no packets this frame


def test_trace_keeps_the_window_in_order() -> None:
    tr = Trace(2, capacity=8)
    for i in range(20):
        tr.append(0.5 * i, [i, -i])
    t, y = tr.arrays(window_s=2.0)
    assert t.tolist() == [7.5, 8.0, 8.5, 9.0, 9.5]
    assert y[0].tolist() == [15, 16, 17, 18, 19] and y[1].tolist() == [-15, -16, -17, -18, -19]
    tr.clear()
    assert tr.arrays(2.0)[0].size == 0 and tr.last_t is None


def test_percentile() -> None:
    p = Percentile(100)
    assert p.p(99) is None
    for v in range(1000):
        p.add(float(v))
    assert p.p(0) == 900.0 and p.p(100) == 999.0


def test_spring_points_run_from_a_to_b() -> None:
    pts = spring_points((0.0, 0.0, 0.0), (2.0, 0.0, 0.0), coils=5, width=0.1)
    assert pts.shape == (12, 2, 3)
    assert np.allclose(pts[0, 0], (0, 0, 0)) and np.allclose(pts[-1, 1], (2, 0, 0))
    assert np.allclose(pts[1:, 0], pts[:-1, 1])  # one connected line
    assert np.abs(pts[..., 2]).max() == pytest.approx(0.1)  # the zig-zag is across the axis


def _peer(listen: str | None = None, connect: str | None = None) -> Any:
    import json

    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([listen] if listen else []))
    conf.insert_json5("connect/endpoints", json.dumps([connect] if connect else []))
    return zenoh.open(conf)


@pytest.mark.live
def test_relays_answer_survives_the_broadcast_that_follows_it() -> None:
    """The relay answers a request on channel/settings and also broadcasts its settings at 1 Hz; when
    both arrive between two dashboard frames, the answer must still reach the page (it was lost before)."""
    from teleop.dashboard.bus_view import RigView
    from teleop.shared.core.messages import encode
    from teleop.shared.runtime.ports import free_port
    from tests.live_util import wait_until

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with _peer(listen=endpoint) as a, _peer(connect=endpoint) as b:
        view = RigView(a, "replyrig")
        pub = b.declare_publisher("teleop/replyrig/channel/settings")
        time.sleep(0.5)  # let the subscription reach the other peer
        base = {"t": 1.0, "ok": True, "error": "", "loss": {"model": "pulse", "rate": 0.2}, "delay_s": 0.0}
        pub.put(encode(base | {"id": "dashboard-ab12cd-7"}))
        pub.put(encode(base | {"t": 1.5, "id": None}))  # the relay's broadcast
        pub.put(encode(base | {"t": 1.6, "id": ""}))  # a replayed log's broadcast

        def both() -> bool:
            view.poll()
            return view.settings is not None and view.settings["t"] == 1.6

        wait_until(both, 5, "the settings messages")
        assert [r["id"] for r in view.replies] == ["dashboard-ab12cd-7"]
        pub.put(encode(base | {"t": 2.0, "id": "dashboard-ffffff-1", "ok": False, "error": "rate out of range"}))

        def answered() -> bool:
            view.poll()
            return len(view.replies) == 2

        wait_until(answered, 5, "another dashboard's answer")
        assert view.replies[-1]["ok"] is False and view.replies[0]["id"] == "dashboard-ab12cd-7"


def test_controls_show_only_their_own_answer() -> None:
    """Two dashboards on one rig: each shows the relay's answer to its own newest request, found among
    the recent answers, and never another dashboard's (their ids differ by a random prefix)."""
    import viser

    from teleop.dashboard.controls import Controls
    from teleop.shared.runtime.ports import free_port

    class _Person:  # a GUI event that came from a browser (a mirror update has client None)
        client = object()

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        sent: list[tuple[str, dict[str, Any]]] = []
        mine, theirs = (Controls(server, lambda k, d: sent.append((k, d)), 1) for _ in range(2))
        mine._set(_Person(), {"rate": 0.2})
        theirs._set(_Person(), {"rate": 0.4})
        (k1, req1), (_k2, req2) = sent
        assert k1 == "channel/set" and req1["id"] != req2["id"]
        ok = {"ok": True, "error": "", "loss": {"rate": 0.2}}
        bad = {"ok": False, "error": "rate 0.4: too high", "loss": {"rate": 0.2}}
        mine.answer([ok | {"id": req1["id"]}, bad | {"id": req2["id"]}])  # theirs is the newest
        theirs.answer([ok | {"id": req1["id"]}, bad | {"id": req2["id"]}])
        assert mine.reply.content == "relay: applied ✓"
        assert theirs.reply.content == "relay: rejected — rate 0.4: too high"
        before = mine.reply.content
        mine._set(_Person(), {"rate": 0.3})  # a newer request: the old answer is not its answer
        mine.answer([bad | {"id": req1["id"]}])
        assert mine.reply.content == before
    finally:
        server.stop()


@pytest.mark.live
def test_odd_messages_and_silent_sites_do_not_fool_or_stop_the_dashboard() -> None:
    """Real sessions, a real RigView and Dashboard (Viser server, no browser). Each of these once
    ended the dashboard with a traceback: an event whose t is not a number, settings whose rate is a
    string, a state whose vectors differ in length, states of a 2-joint robot while the scenario
    has 1. Then the sites fall silent while the relay still sends stats: shown as stopped, not live."""
    import viser

    from teleop.dashboard.app import Dashboard
    from teleop.dashboard.bus_view import RigView
    from teleop.dashboard.model import RigInfo
    from teleop.scenarios import path as scenario_path
    from teleop.shared.core.config import load_scenario
    from teleop.shared.core.messages import encode
    from teleop.shared.runtime.ports import free_port
    from tests.live_util import wait_until

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    p = "teleop/oddrig"
    try:
        with _peer(listen=endpoint) as a, _peer(connect=endpoint) as b:
            scenario = load_scenario(scenario_path("paper_loss2"), ["run.rate_hz=100"])
            view = RigView(a, "oddrig", RigInfo.from_scenario(scenario))
            dash = Dashboard(server, view, scene_hz=30.0)
            time.sleep(0.5)
            state: dict[str, Any] = {"t": 0.0, "q": [0.1], "qd": [0.0], "r": [0.0], "tau": [0.0], "f_ext": [0.0]}
            for k in range(20):  # a healthy start
                b.put(f"{p}/master/state", encode(state | {"seq": k, "t": k / 100}))
                b.put(f"{p}/slave/state", encode(state | {"seq": k, "t": k / 100}))
            odd: list[tuple[str, dict[str, Any]]] = [
                ("events", {"t": None, "source": "x", "event": "y"}),
                ("events", {"t": "soon", "source": "x", "event": "y"}),
                ("channel/settings", {"t": 1.0, "ok": True, "loss": {"model": "pulse", "rate": "0.1"}, "delay_s": []}),
                ("slave/state", state | {"seq": 30, "q": [0.1], "qd": [0.0, 0.0]}),  # lengths differ
                ("slave/state", state | {"seq": 31, "q": []}),
                (
                    "master/state",
                    state | {"seq": 32, "q": [0.1, 0.2], "qd": [0.0, 0.0], "r": [], "tau": [], "f_ext": []},
                ),
            ]
            for key, msg in odd:
                b.put(f"{p}/{key}", encode(msg))
            deep = b"[" * 2000 + b"]" * 2000  # nested past the parser's limit: RecursionError
            for key in ("master/state", "channel/stats", "channel/settings", "events", "master/wave"):
                b.put(f"{p}/{key}", deep)

            def through() -> bool:
                dash.step(time.monotonic())  # raises if a message breaks a frame
                return view.settings is not None and view.master.latest is not None

            wait_until(through, 5, "the odd messages to arrive")
            for _ in range(5):
                dash.step(time.monotonic())
            assert view.bad >= 4 and view.master.latest is not None and len(view.master.latest.q) == 1
            text = dash.status_text(view.status(time.monotonic()), time.monotonic())
            assert "wrong --scenario?" in text and "guessed" not in text, text
            # The sites stop; the relay's stats go on.
            stats = {"t": 2.0, "L": 1.0, "delivered": 40, "dropped": 0, "energy": 0.0}
            t_end = time.monotonic() + 1.5
            while time.monotonic() < t_end:
                b.put(f"{p}/channel/stats", encode(stats))
                dash.step(time.monotonic())
                time.sleep(0.05)
            now = time.monotonic()
            assert view.status(now) == "stopped" and not view.master.fresh(now)
            assert "silent" in dash.status_text("stopped", now)
    finally:
        server.stop()


@pytest.mark.live
def test_replay_announces_the_logs_own_rate(tmp_path: Path) -> None:
    """The dev replay's epoch carries the rate of the logged run (it said 1 kHz for any log, and the
    ghost was drawn on the wrong time step for a 250 Hz one)."""
    from teleop.dashboard.dev_replay import _shape
    from tests.cli_util import teleop

    log = tmp_path / "s250.mcap"
    r = teleop("sim", "paper_loss2", "--duration", "1", "--set", "run.rate_hz=250", "--log", str(log))
    assert r.returncode == 0, r.stderr
    assert _shape(log) == (1, 250.0)


def test_controls_mirror_odd_settings_without_crashing() -> None:
    """A settings message with a 400-digit rate, a boolean period or a string delay moves no widget."""
    import viser

    from teleop.dashboard.controls import Controls
    from teleop.shared.runtime.ports import free_port

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        c = Controls(server, lambda k, d: None, 1)
        before = (c.rate.value, c.period.value, c.delay.value)
        c.mirror({"loss": {"rate": 10**400, "period_s": True}, "delay_s": "2"})
        assert (c.rate.value, c.period.value, c.delay.value) == before
        c.mirror({"loss": {"rate": 0.8, "period_s": 0.1}, "delay_s": 2.0})  # beyond the sliders: at their ends
        assert (c.rate.value, c.period.value, c.delay.value) == (c.rate.max, c.period.min, c.delay.max)
    finally:
        server.stop()


def test_the_recorder_line_says_why_it_stopped() -> None:
    from teleop.dashboard.app import _recorder_text

    ok = {"path": "runs/a.mcap", "writing": True, "messages": 1234}
    assert _recorder_text(ok, True) == "writing `runs/a.mcap` (1,234 messages)"
    full = {"path": "/mnt/a.mcap", "writing": False, "messages": 99, "error": "No space left on device"}
    assert _recorder_text(full, False) == "not running (last file `/mnt/a.mcap`; **failed: No space left on device**)"
    assert _recorder_text(full, True).endswith("**failed: No space left on device**")
    assert _recorder_text(None, True) == "running (no status received yet)"
    assert _recorder_text({"error": 5}, False) == "not running (last file `?`)"  # odd payloads: no crash


@pytest.mark.live
def test_the_page_says_when_the_dashboard_reaches_nobody() -> None:
    """A dashboard whose --connect nothing answers showed "waiting for rig …", as if the rig were not
    running. The page now says that there is no Zenoh link and names the endpoint; once something
    listens there and the link comes, that line goes."""
    import viser

    from teleop.dashboard.app import Dashboard
    from teleop.dashboard.bus_view import RigView
    from teleop.dashboard.model import RigInfo
    from teleop.scenarios import path as scenario_path
    from teleop.shared.core.config import load_scenario
    from teleop.shared.runtime.linkwatch import LinkWatch
    from teleop.shared.runtime.ports import free_port
    from tests.live_util import wait_until

    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nothing listens here yet
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        with _peer(connect=endpoint) as a:
            view = RigView(a, "lonely", RigInfo.from_scenario(load_scenario(scenario_path("paper_loss2"), [])))
            dash = Dashboard(server, view, scene_hz=30.0, link=LinkWatch(a, "dashboard", [endpoint]))
            dash.step(time.monotonic())
            text = dash.status_text(view.status(time.monotonic()), time.monotonic())
            assert "waiting for rig" in text and f"no Zenoh link: nothing answers at {endpoint}" in text, text
            with _peer(listen=endpoint):
                wait_until(lambda: any(LinkWatch(a, "x", [endpoint]).links()), 30, "the link", 0.2)
                text = dash.status_text(view.status(time.monotonic()), time.monotonic())
                assert "waiting for rig" in text and "no Zenoh link" not in text, text
    finally:
        server.stop()


@pytest.mark.live
def test_status_figures_name_what_they_measure_with_units() -> None:
    """Real sessions, a real RigView and Dashboard (Viser server, no browser). The status table reads
    each site's late p99 and wave age with a unit that fits the size (µs below 1 ms, ms above), a
    footnote says what each figure measures and what one tick is at the epoch's rate, and there is no
    relay → dashboard latency (the dashboard's own scheduling, not the rig's). A new epoch (a new run)
    clears the old run's events."""
    import viser

    from teleop.dashboard.app import Dashboard, _duration
    from teleop.dashboard.bus_view import RigView
    from teleop.scenarios import path as scenario_path
    from teleop.shared.core.config import load_scenario
    from teleop.shared.core.messages import encode
    from teleop.shared.runtime.ports import free_port
    from tests.live_util import wait_until

    assert [_duration(x) for x in (None, 0.25, 42.4, 999.4, 999.6, 1250.0, 26764.0, 512_000.0)] == [
        "–",
        "0.2 µs",
        "42 µs",
        "999 µs",
        "1.00 ms",
        "1.25 ms",
        "26.8 ms",
        "512 ms",
    ]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    p = "teleop/figrig"
    try:
        with _peer(listen=endpoint) as a, _peer(connect=endpoint) as b:
            view = RigView(a, "figrig", RigInfo.from_scenario(load_scenario(scenario_path("paper_loss2"), [])))
            dash = Dashboard(server, view, scene_hz=30.0)
            time.sleep(0.5)
            ep = {"epoch_ns": time.time_ns(), "rate_hz": 1000.0, "n_joints": 1}
            b.put(f"{p}/epoch", encode(ep))

            def stepped(cond: Callable[[], bool]) -> Callable[[], bool]:
                def f() -> bool:
                    dash.step(time.monotonic())  # a frame, as the app's loop makes them
                    return cond()

                return f

            wait_until(stepped(lambda: view.epoch is not None), 5, "the epoch")
            state: dict[str, Any] = {"q": [0.0], "qd": [0.0], "r": [0.0], "tau": [0.0], "f_ext": [0.0]}
            t0_ns = time.time_ns()
            for k in range(100):  # in bursts, with the master's put stamps 1 ms apart (teleop.shared.runtime.bus)
                b.put(
                    f"{p}/master/state",
                    encode(state | {"seq": k, "t": k / 1000, "late_us": 40.0, "rx_age_us": 1000.0}),
                    attachment=struct.pack("<q", t0_ns + k * 1_000_000),
                )
                b.put(
                    f"{p}/slave/state",
                    encode(state | {"seq": k, "t": k / 1000, "late_us": 2500.0, "rx_age_us": 3000.0}),
                )
                if k % 25 == 24:
                    time.sleep(0.05)
                    dash.step(time.monotonic())
            b.put(f"{p}/events", encode({"t": 0.05, "source": "master", "event": "peer gone", "detail": {}}))
            b.put(
                f"{p}/channel/stats",
                encode(
                    {"t": 0.1, "L": 1.0, "delivered": 200, "dropped": 3, "energy": 0.0, "generated": 0.0, "lost": 3}
                ),
            )

            def arrived() -> bool:
                dash.step(time.monotonic())
                return (
                    view.master.count == 100
                    and view.slave.count == 100
                    and bool(view.events)
                    and view.stats is not None
                )

            wait_until(arrived, 5, "the states, the event and the stats")
            text = dash.status_text(view.status(time.monotonic()), time.monotonic())
            # the rate from the master's stamps, not from when the bursts arrived
            assert text.count("| loop rate | 1000 Hz |") == 1, text
            assert "| late p99 ¹ | 40 µs | 2.50 ms |" in text, text
            assert "| wave age p50 ² | 1.00 ms | 3.00 ms |" in text, text
            assert (
                "how late a tick started after its deadline, over the last 3,000 states (one tick is 1.00 ms)" in text
            )
            assert "how old the peer's wave was when a tick used it" in text, text
            assert "delivered 200, dropped 3, lost 3 (dropped + passed at L = 0)" in text, text
            assert "relay → dashboard" not in text and "latency" not in text, text
            assert "peer gone" in text, text
            b.put(f"{p}/epoch", encode(ep | {"epoch_ns": ep["epoch_ns"] + 1}))  # the rig restarted
            wait_until(stepped(lambda: not view.events), 5, "the new run")
            assert "peer gone" not in dash.status_text(view.status(time.monotonic()), time.monotonic())
    finally:
        server.stop()


@pytest.mark.live
def test_the_dashboards_puts_declare_json() -> None:
    """What the page sends (``operator``, ``channel/set``) says it is JSON, like every other put on the
    bus, so generic Zenoh tools decode it."""
    from teleop.dashboard.bus_view import RigView
    from teleop.shared.runtime.ports import free_port
    from tests.live_util import wait_until

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    got: list[tuple[str, str, bytes]] = []
    with _peer(listen=endpoint) as a, _peer(connect=endpoint) as b:
        view = RigView(a, "encrig")
        b.declare_subscriber(
            "teleop/encrig/**", lambda s: got.append((str(s.key_expr), str(s.encoding), s.payload.to_bytes()))
        )
        time.sleep(0.5)  # let the subscription reach the other peer
        view.publish("operator", {"kind": "reset"})
        view.publish("channel/set", {"rate": 0.1})
        wait_until(lambda: len(got) >= 2, 5, "the dashboard's puts")
    assert sorted(k for k, _e, _p in got) == ["teleop/encrig/channel/set", "teleop/encrig/operator"]
    assert all(e == "application/json" for _k, e, _p in got), got
