"""The scenario's limits on what the operator can do to the master (docs/contract.md, the operator
message), the bound on pending pulses, the physical bounds of a site's state and the length check of
the control path's payloads: pure logic, no processes (the live rig under the same hostile input is in
tests/test_live_hostile_operator.py). Each test failed on the code before the limits existed."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from teleop.channel.relay import RelayCore
from teleop.master_site.operator import OperatorInput, PendingPulses
from teleop.scenarios import path as scenario_path
from teleop.shared.core.commands import parse_command
from teleop.shared.core.config import ConfigError, load_scenario
from teleop.shared.core.loss import TO_SLAVE
from teleop.shared.core.messages import decode_wave, encode
from teleop.shared.runtime.live_site import Receiver

DT = 0.001


def _operator(*sets: str) -> OperatorInput:
    s = load_scenario(scenario_path("paper_loss2"), list(sets))
    return OperatorInput(replace(s.operator, kind="none"), s.base_dir, 1, DT)


def _cmd(text: str) -> dict[str, object]:
    return parse_command(text.encode(), 1)


def test_a_huge_pulse_is_rejected_and_the_force_never_passes_the_limit() -> None:
    """{"amplitude": [1e300]} sent the master to 4e299 m."""
    op = _operator()
    why = op.apply(_cmd('{"kind": "pulse", "amplitude": [1e300], "width_s": 0.5}'), 1.0)
    assert why is not None and "operator.force_limit_n = 50 N" in why
    assert op.force(1100, 1.1).tolist() == [0.0]
    assert op.rejected == {"force": 1} and op.accepted == 0
    # Pulses that are each within the limit are saturated as a sum, every tick.
    for i in range(5):
        assert op.apply(_cmd('{"kind": "pulse", "amplitude": [30.0], "width_s": 0.5}'), 2.0 + i * DT) is None
    assert op.force(2010, 2.01).tolist() == [50.0] and op.saturated_ticks == 1
    # So is the handle, however far its target (a spring stretched to 1e300 m, even to inf force).
    op.apply(_cmd('{"kind": "reset"}'), 3.0)
    op.apply(_cmd('{"kind": "handle", "target": [-1e308], "active": true}'), 3.0)
    assert op.force(3000, 3.0, np.array([1e308]), np.array([0.0])).tolist() == [-50.0]


def test_the_limits_are_the_scenarios_and_each_rejection_names_its_limit() -> None:
    op = _operator("operator.force_limit_n=5", "operator.pulse_max_width_s=2", "operator.pulses_max=3")
    assert "operator.force_limit_n = 5 N" in str(op.apply(_cmd('{"kind": "pulse", "amplitude": [6]}'), 1.0))
    assert "operator.pulse_max_width_s = 2 s" in str(op.apply(_cmd('{"kind": "pulse", "width_s": 2.5}'), 1.0))
    for _ in range(3):
        assert op.apply(_cmd('{"kind": "pulse", "amplitude": [2], "width_s": 2}'), 1.0) is None
    assert "operator.pulses_max = 3" in str(op.apply(_cmd('{"kind": "pulse", "width_s": 1}'), 1.0))
    assert op.force(1000, 1.0).tolist() == [5.0]  # 3 × 2 N, saturated
    assert op.rejected == {"force": 1, "width": 1, "pending": 1}
    assert op.force(3000, 3.0).tolist() == [0.0]  # all three ended at t = 3
    assert op.apply(_cmd('{"kind": "pulse", "width_s": 1}'), 3.0) is None  # room again


def test_commands_beyond_the_rate_are_rejected_but_letting_go_never_is() -> None:
    op = _operator("operator.commands_max_hz=10")  # a bucket of 2 (0.2 s worth)
    handle = '{"kind": "handle", "target": [0.1], "active": true}'
    assert [op.apply(_cmd(handle), 1.0) is None for _ in range(4)] == [True, True, False, False]
    assert "operator.commands_max_hz = 10" in str(op.apply(_cmd(handle), 1.0))
    assert op.apply(_cmd('{"kind": "handle", "active": false}'), 1.0) is None and not op.needs_task_state
    assert op.apply(_cmd(handle), 1.1) is None  # one token back after 0.1 s
    assert op.rejected == {"rate": 3}


def test_the_issues_flood_of_tiny_long_pulses_stays_bounded() -> None:
    """55 000 pulses of 1e-9 N: the master kept 4451 of them and rebuilt that list every tick."""
    op = _operator("operator.commands_max_hz=1000")
    for i in range(55_000):
        op.apply(_cmd('{"kind": "pulse", "amplitude": [1e-9], "width_s": 3600}'), i * 1e-4)
    assert op.accepted == 0 and op.rejected == {"width": 55_000} and len(op.pulses) == 0
    for i in range(55_000):  # within the width: the count is bounded (and the rate too)
        op.apply(_cmd('{"kind": "pulse", "amplitude": [1e-9], "width_s": 10}'), i * 1e-4)
    assert len(op.pulses) == 32 and op.accepted == 32
    assert op.force(10_000, 5.0)[0] == pytest.approx(32e-9)


@given(
    st.lists(
        st.tuples(st.floats(0.0, 2.0), st.floats(0.001, 1.0), st.floats(-10.0, 10.0)),  # (dt to next, width, amp)
        max_size=60,
    )
)
def test_pending_pulses_sum_what_a_full_rescan_sums(pulses: list[tuple[float, float, float]]) -> None:
    pp = PendingPulses(1, capacity=8)
    kept: list[tuple[float, float]] = []  # (t_end, amplitude): the reference, rescanned every step
    t = 0.0
    for gap, width, amp in pulses:
        t += gap
        kept = [(t1, a) for t1, a in kept if t < t1]
        got = pp.total(t)
        assert got[0] == pytest.approx(sum(a for _, a in kept), abs=1e-9)
        added = pp.add(t + width, np.array([amp]))
        assert added == (len(kept) < 8) and len(pp) <= 8
        if added:
            kept.append((t + width, amp))
    assert pp.total(t + 10.0).tolist() == [0.0]  # exactly zero once all have ended (no rounding drift)


def test_pending_pulses_cost_nothing_on_a_tick_that_ends_none() -> None:
    """O(1) a tick: the sum is kept, not rebuilt, while no pulse ends (it is the same object)."""
    pp = PendingPulses(2, capacity=32)
    for i in range(32):
        pp.add(100.0 + i, np.array([1.0, -1.0]))
    first = pp.total(0.0)
    assert all(pp.total(k * DT) is first for k in range(1, 1000)) and first.tolist() == [32.0, -32.0]
    assert pp.total(100.5).tolist() == [31.0, -31.0] and len(pp) == 31


def test_operator_limits_are_validated_like_every_field() -> None:
    src = scenario_path("paper_loss2")
    for bad, field in (
        ("operator.force_limit_n=0", "operator.force_limit_n"),
        ("operator.force_limit_n=1e300", "operator.force_limit_n"),
        ("operator.pulse_max_width_s=-1", "operator.pulse_max_width_s"),
        ("operator.pulses_max=1.5", "operator.pulses_max"),
        ("operator.pulses_max=100000", "operator.pulses_max"),
        ("operator.commands_max_hz=0", "operator.commands_max_hz"),
        ("live.q_max=0", "live.q_max"),
        ("live.qd_max=nan", "live.qd_max"),
    ):
        with pytest.raises(ConfigError) as e:
            load_scenario(src, [bad])
        assert str(e.value).startswith(f"{field}: "), e.value
    with pytest.raises(ConfigError, match=r"^operator\.amplitude\[0\]: \|60\| N is above operator\.force_limit_n"):
        load_scenario(src, ["operator.amplitude=60"])
    with pytest.raises(ConfigError, match=r"^slave\.q0: is beyond live\.q_max = 2"):
        load_scenario(src, ["live.q_max=2", "slave.q0=[3.0]"])
    s = load_scenario(src, ["slave.q0=[7.0]"])  # the default bounds grow with the scenario's lengths
    assert (s.live.q_max, s.live.qd_max) == (7000.0, 70000.0)
    assert s.live.in_bounds([6999.0], [0.0]) and not s.live.in_bounds([7001.0], [0.0])
    assert not s.live.in_bounds([float("nan")], [0.0]) and not s.live.in_bounds([0.0], [-1e5])


def test_oversized_payloads_are_dropped_by_length_before_decoding() -> None:
    """One 8 MB wave cost the relay 220 ms in decode_wave."""
    big = encode({"seq": 5, "t": 0.005, "wave": [0.0] * 1_000_000})
    assert len(big) > 1_000_000 and decode_wave(big, 1) is None
    assert decode_wave(encode({"seq": 5, "t": 0.005, "wave": [-1.2345678901234567e-300]}), 1) is not None
    rx = Receiver(1, DT, 3, False, 50.0, 1000)
    assert rx.offer(big, 10, 0) is False and rx.counts["bad"] == 1 and "bytes is longer than" in rx.last_bad
    s = load_scenario(scenario_path("paper_loss2"))
    core = RelayCore(s.channel, 0, 1000.0, 1)
    assert core.receive(TO_SLAVE, big, 10) == [] and core.bad == 1 and "bytes is longer than" in core.last_bad


def test_the_pages_pulse_inputs_end_at_the_limits() -> None:
    import viser

    from teleop.dashboard.controls import Controls
    from teleop.shared.runtime.ports import free_port

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        sent: list[tuple[str, dict[str, object]]] = []
        c = Controls(server, lambda k, d: sent.append((k, d)), 1)
        assert (c.amplitude.min, c.amplitude.max, c.width.max) == (-50.0, 50.0, 10.0)
        c.amplitude.value = 1e300  # typed into the page
        c.width.value = 3600.0
        c.force_pulse()
        assert sent == [("operator", {"kind": "pulse", "amplitude": [50.0], "width_s": 10.0})]
    finally:
        server.stop()


def test_the_simulator_uses_the_same_physical_bounds() -> None:
    """``teleop sim`` reports DIVERGED where a live site would stop: the state beyond live.q_max."""
    from teleop.shared.core.sim import simulate
    from teleop.shared.core.summary import summarize_sim

    sets = ["run.duration_s=5", "operator.amplitude=5"]
    inside = summarize_sim(simulate(load_scenario(scenario_path("paper_loss2"), sets)))
    assert inside.diverged_t == -1.0, inside
    out = summarize_sim(simulate(load_scenario(scenario_path("paper_loss2"), [*sets, "live.q_max=0.6"])))
    assert 1.0 < out.diverged_t < 5.0 and out.verdict().startswith("DIVERGED: the state is out of bounds"), out


def test_a_trace_beyond_the_force_limit_is_saturated_in_the_simulator_as_in_the_master(tmp_path: Path) -> None:
    """A trace file is not validated against operator.force_limit_n row by row: the simulator's F_h
    is clipped to it, as the live master clips its total (one rule for both)."""
    from teleop.shared.core.sim import simulate

    trace = tmp_path / "push.csv"
    trace.write_text("t,f\n0.0,0.0\n0.1,1e6\n0.2,-1e6\n0.3,0.0\n")
    s = load_scenario(
        scenario_path("paper_loss2"),
        ["run.duration_s=0.4", "operator.kind='trace'", f"operator.file='{trace}'", "operator.force_limit_n=20"],
    )
    f_h = simulate(s).f_h[:, 0]
    assert f_h.max() == pytest.approx(20.0) and f_h.min() == pytest.approx(-20.0)
    assert np.count_nonzero(np.abs(f_h) == 20.0) > 100  # saturated for most of the push, not one tick
