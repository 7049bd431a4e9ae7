"""The whole loop in the offline simulator against the behaviours of docs/design.md §3.

Scenarios are built here from the paper's settings (M = 1, b = K = 1.2, λ = 1, unequal initial
positions, mass-spring-damper environment) with short runs; each test names the behaviour it checks.
Expected values come from the design (or from a derivation in the test's docstring), never from a
previous run of the code.
"""

from __future__ import annotations

import itertools
import json
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from teleop.shared.core.config import Scenario, parse_scenario
from teleop.shared.core.loss import loss_form
from teleop.shared.core.sim import SimResult, simulate
from teleop.shared.core.summary import summarize, summarize_sim
from tests.cli_util import run as run_child

F64 = NDArray[np.float64]
DELAYS = [0.0, 0.05, 0.2]
E_TOL = 1e-12  # rounding of the ledger's running sum

BASE: dict[str, Any] = {
    "run": {"duration_s": 20.0, "rate_hz": 500, "seed": 0},
    "robot": {"model": "mass", "mass": 1.0},
    "master": {"q0": [0.0]},
    "slave": {"q0": [0.5]},
    "control": {"b": 1.2, "lam": 1.0},
    "channel": {"delay_s": 0.0, "loss": {"model": "none"}},
}


def scenario(edits: dict[str, Any] | None = None) -> Scenario:
    """BASE with ``edits`` merged in section by section (``{"channel": {"loss": {...}}}``)."""

    def merge(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
        out = dict(a)
        for k, v in b.items():
            out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
        return out

    return parse_scenario(merge(BASE, edits or {}))


def run(edits: dict[str, Any] | None = None, live_rules: bool = False) -> SimResult:
    return simulate(scenario(edits), live_rules=live_rules)


def error(res: SimResult) -> F64:
    """|q_m − q_s| at each tick (joint-space distance)."""
    return np.asarray(np.linalg.norm(res.q_m - res.q_s, axis=1))


def rms(x: F64) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def at(res: SimResult, t_s: float) -> int:
    return min(round(t_s * res.scenario.run.rate_hz), res.t.size - 1)


def passive(res: SimResult) -> bool:
    """E_ch ≥ 0 at every tick (up to the rounding of its running sum)."""
    return bool(res.energy.min() >= -E_TOL)


def extrema(x: F64) -> int:
    """How many times x turns (sign changes of its increments, ignoring rounding-level steps)."""
    dx = np.diff(x)
    dx = dx[np.abs(dx) > 1e-12]
    return int(np.sum(np.diff(np.sign(dx)) != 0))


def time_to_fraction(res: SimResult, x: F64, fraction: float) -> float:
    """First time after which |x| stays below ``fraction`` of its initial value."""
    above = np.flatnonzero(np.abs(x) > fraction * abs(x[0]))
    return float(res.t[above[-1] + 1]) if above.size else 0.0


# ------------------------------------------------------------------ §2 the channel's ledger


@pytest.mark.parametrize(("delay_s", "d"), [(0.0, 1), (0.05, 25), (0.2, 100)])
def test_channel_energy_is_the_energy_in_flight(delay_s: float, d: int) -> None:
    """§2: E_ch = what entered minus what left. Lossless, a packet made at tick k enters the ledger at k
    and leaves at its release tick k + d − 1, so at tick j the ledger holds exactly the d − 1 packets made
    at j − d + 2 … j: E_ch[j] = Σ dt (u_m² + v_s²)/2 over them."""
    res = run({"run": {"duration_s": 4.0}, "channel": {"delay_s": delay_s}})
    dt = res.scenario.run.dt_s
    per_packet = dt * (np.sum(res.u_m**2, axis=1) + np.sum(res.v_s**2, axis=1)) / 2.0
    window = np.convolve(per_packet, np.ones(d - 1))[: per_packet.size] if d > 1 else np.zeros(per_packet.size)
    assert np.allclose(res.energy, window, rtol=1e-9, atol=1e-15)
    assert res.generated[-1] == 0.0 and res.dropped[-1] == 0
    assert res.delivered[-1] == 2 * (res.t.size - (d - 1))  # the last d − 1 of each direction are in flight


# ------------------------------------------------------------------ §3.1 zero loss, free motion


@pytest.mark.parametrize("delay_s", DELAYS)
def test_free_motion_synchronises_and_comes_to_rest(delay_s: float) -> None:
    """§3.1: zero loss, any constant delay, free motion, initial offset: q_m − q_s → 0 and q̇ → 0,
    without overshoot (K = b: no reflections), and the channel stays passive.

    Where they meet: with τ̄ the only input, M ṙ_m = −(b/2)(r_m − r_s*), M ṙ_s = (b/2)(r_m* − r_s)
    (K = b, lossless), so σ = r_m + r_s obeys M σ̇ = −(b/2)(σ − σ(t − T)) and
    M σ + (b/2) ∫_{t−T}^{t} σ is conserved (T = d·dt, zero waves before the first arrival). At rest
    σ∞ = σ₀ M/(M + bT/2) and both sit at q∞ = σ∞/(2λ): not at 0 unless σ₀ = 0 (next test).
    """
    res = run({"channel": {"delay_s": delay_s}})
    e = error(res)
    assert e[-1] < 1e-5 * e[0]
    assert np.max(e) <= e[0] + 1e-12
    assert max(abs(res.qd_m[-1, 0]), abs(res.qd_s[-1, 0])) < 1e-5
    assert passive(res)
    s = res.scenario
    m, b, lam = s.master.robot.mass, s.control.b, s.control.lam
    d = max(1, round(delay_s * s.run.rate_hz))
    sigma0 = lam * (s.master.q0[0] + s.slave.q0[0])
    q_inf = sigma0 * m / (m + b * d * s.run.dt_s / 2.0) / (2.0 * lam)
    assert res.q_m[-1, 0] == pytest.approx(q_inf, rel=1e-4)
    assert res.q_s[-1, 0] == pytest.approx(q_inf, rel=1e-4)


@pytest.mark.parametrize("delay_s", DELAYS)
def test_positions_decay_to_zero_when_r_sums_to_zero(delay_s: float) -> None:
    """§3.1, 'with λ > 0 both positions also decay to 0': true when the initial r_m + r_s is 0 (here
    q_m0 = −q_s0); the equilibrium set is r_m = r_s = const, see the previous test."""
    res = run({"master": {"q0": [-0.25]}, "slave": {"q0": [0.25]}, "channel": {"delay_s": delay_s}})
    assert np.abs(res.q_m[-1]).max() < 1e-5 and np.abs(res.q_s[-1]).max() < 1e-5
    assert error(res)[-1] < 1e-5


def test_larger_delay_is_slower_but_never_unstable() -> None:
    """§3.1: the error takes longer to halve as the delay grows (nothing moves the slave towards the
    master before the master's first wave arrives), and every delay still converges."""
    halving = []
    for delay_s in (0.0, 0.2, 0.5, 1.0):
        res = run({"run": {"duration_s": 15.0, "rate_hz": 1000}, "channel": {"delay_s": delay_s}})
        e = error(res)
        halving.append(time_to_fraction(res, e, 0.5))
        assert e[-1] < 1e-3 * e[0]
        assert np.abs(np.r_[res.q_m, res.q_s]).max() <= 0.5 + 1e-12
        assert passive(res)
    assert all(a < b for a, b in itertools.pairwise(halving)), halving


# ------------------------------------------------------------------ §3.2 pulse on the master, msd


@pytest.mark.parametrize("delay_s", DELAYS)
def test_pulse_on_master_with_msd_environment_returns_to_zero(delay_s: float) -> None:
    """§3.2 (paper Fig. sim2): a 1 N, 1 s force on the master while the slave touches a spring-damper;
    once it ends, every signal returns to zero."""
    res = run(
        {
            "run": {"duration_s": 30.0},
            "slave": {"q0": [0.0]},
            "operator": {"kind": "pulse", "amplitude": 1.0, "start_s": 1.0, "width_s": 1.0},
            "environment": {"kind": "msd", "damping": 1.0, "stiffness": 2.0},
            "channel": {"delay_s": delay_s},
        }
    )
    assert np.abs(res.q_m).max() > 0.3 and np.abs(res.q_s).max() > 0.05 and np.abs(res.f_e).max() > 0.1
    for name in ("q_m", "q_s", "qd_m", "qd_s", "r_m", "r_s", "u_m", "v_m", "u_s", "v_s", "tau_m", "tau_s", "f_e"):
        assert np.abs(getattr(res, name)[-1]).max() < 1e-4, name
    assert passive(res)


# ------------------------------------------------------------------ §3.3 pulse / fejer loss

LOSS_WINDOWS = {"period_s": 2.0, "rate": 0.1, "phase_s": 0.5}  # 0.2 s windows at t = 0.5, 2.5, 4.5, ...


@pytest.mark.parametrize("delay_s", DELAYS)
@pytest.mark.parametrize(
    ("form", "apply"), [("pulse", "scale"), ("fejer", "scale"), ("pulse", "drop"), ("fejer", "drop")]
)
def test_periodic_loss_is_passive_bounded_and_recovers(form: str, apply: str, delay_s: float) -> None:
    """§3.3: with pulse/fejer loss (scale, or drop + zero) the channel is passive at every tick, the
    tracking error never exceeds the initial offset, and after each window it keeps falling: at the
    start of every window it is smaller than at the start of the previous one, and it ends near 0."""
    loss = {"model": form, "apply": apply, **LOSS_WINDOWS}
    res = run({"run": {"duration_s": 12.0}, "channel": {"delay_s": delay_s, "on_missing": "zero", "loss": loss}})
    ch = res.to_slave
    if apply == "scale":
        assert ch.factor.min() < 0.7  # the windows are there
        assert res.dropped[-1] == 0  # scale mode delivers every packet ...
        zero = int(np.sum(ch.factor == 0.0) + np.sum(res.to_master.factor == 0.0))
        assert res.lost[-1] == zero  # ... and the L = 0 ones are the lost ones (pulse: > 0; fejer: 0)
        assert (zero > 0) is (form == "pulse")
    else:
        assert res.dropped[-1] > 0
        assert res.lost[-1] == res.dropped[-1]
    assert passive(res)
    assert res.generated[-1] == 0.0
    e = error(res)
    assert e.max() <= e[0] + 1e-12
    at_window = [e[at(res, 0.5 + 2.0 * k)] for k in range(6)]
    assert all(a > b for a, b in itertools.pairwise(at_window)), at_window
    assert e[-1] < 2e-3 * e[0]


@pytest.mark.parametrize("form", ["pulse", "fejer"])
def test_higher_loss_rate_means_worse_tracking(form: str) -> None:
    """§3.3 (paper Figs. sim4, sim5): α/T = 0 < 0.05 < 0.1 < 0.2 gives an ever larger RMS error, in
    the initial-offset run and while the operator drives the master against a spring-damper."""
    cases: list[dict[str, Any]] = [
        {"channel": {"delay_s": 0.05}},
        {
            "slave": {"q0": [0.0]},
            "operator": {"kind": "sine", "amplitude": 1.0, "start_s": 0.0, "frequency_hz": 0.25},
            "environment": {"kind": "msd", "damping": 1.0, "stiffness": 2.0},
            "channel": {"delay_s": 0.05},
        },
    ]
    for case in cases:
        errs = []
        for rate in (0.0, 0.05, 0.1, 0.2):
            loss = {"model": form, **LOSS_WINDOWS, "rate": rate}
            edits = {**case, "run": {"duration_s": 12.0}, "channel": {**case["channel"], "loss": loss}}
            errs.append(rms(error(run(edits))))
        assert all(b > a * 1.001 for a, b in itertools.pairwise(errs)), errs


# ------------------------------------------------------------------ §3.4 fourier and paper forms


def _driven(form: str, delay_s: float = 0.0, **extra: Any) -> dict[str, Any]:
    """The operator drives the master with a sine (so the waves carry something at every tick)."""
    return {
        "run": {"duration_s": 10.0},
        "slave": {"q0": [0.0]},
        "operator": {"kind": "sine", "amplitude": 2.0, "start_s": 0.0, "frequency_hz": 0.25},
        "channel": {"delay_s": delay_s, "loss": {"model": form, "period_s": 2.0, "rate": 0.02, "terms": 20}},
        **extra,
    }


def test_fourier_overshoot_generates_energy_at_those_packets() -> None:
    """§3.4: wherever the truncated series has |L| > 1 the channel generates energy. With the minimum
    delay (one tick) a packet enters and leaves the ledger in the same tick, so the ledger's step at
    tick k is (1 − L²)(u_m² + v_s²)/2·dt: negative exactly at the overshooting packets. ``generated``
    adds up Σ dt (L² − 1)⁺ |w|²/2 over both directions."""
    res = run(_driven("fourier"))
    level = res.to_slave.factor
    loss = res.scenario.channel.loss
    assert np.array_equal(level, loss_form("fourier", res.t, loss.period_s, loss.rate, loss.terms))  # L(t of packet)
    assert np.array_equal(level, res.to_master.factor)
    over = np.abs(level) > 1.0
    assert 0.4 < over.mean() < 0.6  # "about half of the ticks"
    step = np.diff(np.concatenate(([0.0], res.energy)))
    carried = np.sum(res.u_m**2, axis=1) + np.sum(res.v_s**2, axis=1)
    clear = (carried > 1e-12) & (np.abs(level**2 - 1.0) > 1e-9)
    assert np.array_equal((step < 0.0)[clear], over[clear])
    dt = res.scenario.run.dt_s
    expected = np.cumsum(dt * np.clip(level**2 - 1.0, 0.0, None) * carried / 2.0)
    assert np.allclose(res.generated, expected, rtol=1e-9, atol=1e-15)
    assert res.generated[-1] > 0.0


def test_fourier_generation_is_reported(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """§3.4 'the system must report both, not hide them': the summary and `teleop sim --json` carry a
    positive ``generated`` for fourier and exactly 0 for fejer (the contrast shows the check can fail)."""
    from teleop.cli.main import main

    for form, positive in (("fourier", True), ("fejer", False)):
        res = run(_driven(form))
        summ = summarize_sim(res)
        assert (summ.generated > 0.0) is positive
        assert any(line.startswith("generated") for line in summ.lines())
        # The one-word verdict does not call a run that generated energy simply "passive".
        assert (summ.verdict() == "passive") is not positive
        path = tmp_path / f"{form}.toml"
        path.write_text(
            "[run]\nduration_s = 4.0\nrate_hz = 500\n[slave]\nq0 = [0.5]\n"
            f"[channel.loss]\nmodel = '{form}'\nperiod_s = 2.0\nrate = 0.02\n"
        )
        assert main(["sim", str(path), "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        assert (out["generated"] > 0.0) is positive


def test_fourier_30s_paper_run_stays_net_passive() -> None:
    """§3.4's own numbers: 30 s, α/T = 0.02, N = 20, T = 10 s (the paper's pulse-on-master, spring-damper,
    offset run): about half of the ticks generate energy, yet the loss window absorbs more and the
    running E_ch stays positive."""
    res = run(
        {
            "run": {"duration_s": 30.0, "rate_hz": 1000},
            "operator": {"kind": "pulse", "amplitude": 1.0, "start_s": 1.0, "width_s": 1.0},
            "environment": {"kind": "msd", "damping": 1.0, "stiffness": 2.0},
            "channel": {"loss": {"model": "fourier", "period_s": 10.0, "rate": 0.02, "terms": 20}},
        }
    )
    step = np.diff(np.concatenate(([0.0], res.energy)))
    assert 0.4 < np.mean(step < 0.0) < 0.6
    assert res.generated[-1] > 0.0
    assert res.energy.min() > 0.0
    verdict = summarize_sim(res).verdict()  # said as such, not as a plain "passive"
    assert verdict.startswith("net passive: E_ch ≥ 0 throughout, but packets with |L| > 1 generated "), verdict


def test_paper_form_is_passive_but_destroys_transparency() -> None:
    """§3.4: the printed series keeps |L| < 1 (passive, nothing generated) but, with no DC term and a
    sign that flips, the slave barely follows: its motion is a fraction of the master's and the tracking
    error is of the size of the master's motion, several times worse than with fejer or pulse."""
    quality = {}
    for form in ("pulse", "fejer", "paper"):
        res = run(_driven(form, delay_s=0.05, control={"b": 5.0}))
        if form == "paper":
            assert np.abs(res.to_slave.factor).max() < 1.0
            assert res.to_slave.factor.min() < 0.0
        assert passive(res) and res.generated[-1] == 0.0
        scale = rms(res.q_m[:, 0])
        quality[form] = (rms(res.q_s[:, 0]) / scale, rms(error(res)) / scale)
    for good in ("pulse", "fejer"):
        assert quality["paper"][0] < 0.5 * quality[good][0], quality
        assert quality["paper"][1] > 2.5 * quality[good][1], quality


# ------------------------------------------------------------------ §3.5 K ≠ b


def test_mismatched_gains_reflect_waves_and_echo() -> None:
    """§3.5: with K = b the error decays without a single turn (no reflection); with K = 10 b the
    reflected waves come back every round trip and the error oscillates (it turns many times), and the
    echo gets worse as the delay grows (larger total variation of the error)."""
    variation = []
    for delay_s in (0.1, 0.2, 0.4):
        base = {"run": {"duration_s": 20.0}, "channel": {"delay_s": delay_s}}
        matched = run(base)
        e = matched.q_m[:, 0] - matched.q_s[:, 0]
        assert extrema(e) == 0
        assert np.sum(np.abs(np.diff(e))) == pytest.approx(abs(e[0] - e[-1]), abs=1e-9)
        mismatched = run({**base, "control": {"b": 1.2, "k_m": 12.0, "k_s": 12.0}})
        e = mismatched.q_m[:, 0] - mismatched.q_s[:, 0]
        assert extrema(e) >= 5
        assert passive(mismatched)  # reflections are lossless, not active
        variation.append(np.sum(np.abs(np.diff(e))) / abs(e[0]))
        assert variation[-1] > 1.001  # it goes back and forth, not just down
    assert all(a < b for a, b in itertools.pairwise(variation)), variation


# ------------------------------------------------------------------ §3.6 total loss


TOTAL_LOSS = [
    {"model": "bernoulli", "p": 1.0, "apply": "scale"},
    {"model": "bernoulli", "p": 1.0, "apply": "drop"},
    {"model": "pulse", "period_s": 100.0, "rate": 0.999, "apply": "scale"},
    {"model": "pulse", "period_s": 100.0, "rate": 0.999, "apply": "drop"},
]


@pytest.mark.parametrize("loss", TOTAL_LOSS, ids=lambda c: f"{c['model']}-{c['apply']}")
def test_total_loss_leaves_each_side_locally_damped(loss: dict[str, Any]) -> None:
    """§3.6: with nothing getting through, each side sees a zero wave, i.e. its coupling is a damper
    K b/(K + b) = b/2 to ground: M ṙ = −(b/2) r. So the slave ignores the operator completely, its r
    decays as e^{−bt/(2M)}, the master stays bounded under the operator's pulse and comes to rest."""
    edits = {
        "run": {"duration_s": 15.0},
        "operator": {"kind": "pulse", "amplitude": 1.0, "start_s": 1.0, "width_s": 1.0},
        "channel": {"delay_s": 0.05, "loss": loss},
    }
    res = run(edits)
    alone = run({**edits, "operator": {"kind": "none"}})
    assert np.array_equal(res.q_s, alone.q_s)
    assert np.all(res.u_s == 0.0) and np.all(res.v_m == 0.0)
    b, m = res.scenario.control.b, res.scenario.slave.robot.mass
    r0 = res.r_s[0, 0]
    assert np.allclose(res.r_s[:, 0], r0 * np.exp(-b * res.t / (2.0 * m)), rtol=0.0, atol=2e-3 * abs(r0))
    assert np.abs(res.q_m).max() < 1.0
    assert np.abs(res.r_m[-1]).max() < 1e-3 and np.abs(res.r_s[-1]).max() < 1e-3
    assert passive(res)


def test_total_loss_check_fails_when_the_channel_works() -> None:
    """Contrast: with the channel up, the operator's pulse does reach the slave."""
    edits = {
        "run": {"duration_s": 15.0},
        "operator": {"kind": "pulse", "amplitude": 1.0, "start_s": 1.0, "width_s": 1.0},
    }
    assert not np.allclose(run(edits).q_s, run({**edits, "operator": {"kind": "none"}}).q_s, atol=1e-3)


# ------------------------------------------------------------------ the erratum: the printed sign

PRINTED_SIGN = r"""
import json, sys
import numpy as np
import teleop.shared.core.step as step
from teleop.shared.core.config import parse_scenario
from teleop.shared.core.sim import simulate
from teleop.shared.core.wave import master_coupling

def printed_sign(r_m, v_m, b, k_m):
    u_m, f_md, r_md = master_coupling(r_m, v_m, b, k_m)
    return u_m, -f_md, r_md

out = {}
for delay_s in (0.0, 0.2):
    raw = {"run": {"duration_s": 10.0, "rate_hz": 200}, "slave": {"q0": [0.5]}, "channel": {"delay_s": delay_s}}
    for name, coupling in (("erratum", master_coupling), ("printed", printed_sign)):
        step.master_coupling = coupling
        res = simulate(parse_scenario(raw))
        out[f"{name}@{delay_s}"] = {
            "stored": (res.stored_m + res.stored_s).tolist()[::100],
            "max_q": float(np.abs(np.r_[res.q_m, res.q_s]).max()),
        }
json.dump(out, sys.stdout)
"""


@pytest.mark.live
def test_printed_master_sign_is_unstable() -> None:
    """docs/design.md §1 erratum: the paper prints F_md = K_m (r_md − r_m), i.e. τ̄_m = +K_m (r_m − r_md): positive
    feedback. To show it without re-implementing the tick, a child process runs the library's own
    simulator uncompiled (TELEOP_NO_JIT=1, so module globals can be swapped) twice: as shipped, and with
    ``teleop.shared.core.step.master_coupling`` wrapped to return −F_md (u_m and r_md unchanged: the printed sign
    cannot be solved consistently with the scattering relations at K = b, where its r_md is singular).
    Shipped: the stored energy ½ rᵀM r only falls and |q| stays within the initial offset. Printed: the
    stored energy grows without bound and the positions run away."""
    env = dict(os.environ, TELEOP_NO_JIT="1")
    proc = run_child([sys.executable, "-c", PRINTED_SIGN], env=env)
    assert proc.returncode == 0, proc.stderr
    runs = json.loads(proc.stdout)
    for delay_s in (0.0, 0.2):
        good, bad = runs[f"erratum@{delay_s}"], runs[f"printed@{delay_s}"]
        assert good["stored"][-1] < good["stored"][0] and good["max_q"] <= 0.5 + 1e-12
        assert bad["stored"][-1] > 50.0 * bad["stored"][0]
        assert all(b_ > a for a, b_ in zip(bad["stored"][5:], bad["stored"][6:], strict=False))
        assert bad["max_q"] > 2.0


# ------------------------------------------------------------------ planar 2R arms

ARMS: dict[str, Any] = {
    "run": {"duration_s": 15.0, "rate_hz": 1000},
    "robot": {"model": "planar2r", "l1": 1.0, "l2": 0.8, "m1": 1.5, "m2": 1.0, "gravity": 9.81},
    "master": {"q0": [0.3, 0.5]},
    "slave": {"q0": [-0.2, 1.0]},
    "control": {"b": 2.0, "lam": 1.0},
    "channel": {"delay_s": 0.02},
}


def test_planar2r_arms_synchronise() -> None:
    """Two 2R arms under gravity, zero loss, 20 ms delay, start 0.7 rad apart: they meet and come to rest
    together (gravity is compensated, so they stop wherever they meet)."""
    res = run(ARMS)
    e = error(res)
    assert e[-1] < 1e-4 * e[0]
    assert np.abs(res.qd_m[-1]).max() < 1e-4 and np.abs(res.qd_s[-1]).max() < 1e-4
    assert np.allclose(res.x_m[-1], res.x_s[-1], atol=1e-4)
    assert passive(res)
    # Contrast: with every packet lost each arm only damps its own r, so each heads for q = 0 on its own
    # (r = q̇ + λq → 0); the connected arms instead meet well away from 0, and much sooner.
    alone = run({**ARMS, "channel": {"delay_s": 0.02, "loss": {"model": "bernoulli", "p": 1.0}}})
    assert np.abs(alone.q_m[-1]).max() < 0.01 and np.abs(alone.q_s[-1]).max() < 0.01
    assert np.abs(res.q_m[-1]).max() > 0.3
    assert error(alone)[at(alone, 5.0)] > 3.0 * e[at(res, 5.0)]


@pytest.mark.parametrize("on_missing", ["hold", "zero"])
def test_live_rules_grace_then_watchdog(on_missing: str) -> None:
    """``simulate(live_rules=True)``: in a drop window the receiver keeps the last packet for
    ``live.grace_ticks`` ticks, then applies ``on_missing``, and from ``watchdog_ms`` on it uses a zero
    wave and no packet (the peer is gone), until packets return; the lockstep rules keep holding (hold)
    or zero at once (zero), never a grace."""
    from teleop.shared.core.sim import watchdog_ticks

    over = {
        "run": {"duration_s": 2.0},
        "channel": {
            "on_missing": on_missing,
            "loss": {"model": "pulse", "apply": "drop", "rate": 0.05, "phase_s": 1.0},
        },
    }
    lock, live = run(over), run(over, live_rules=True)
    s = live.scenario
    w, g = watchdog_ticks(s), s.live.grace_ticks
    hz = round(s.run.rate_hz)
    assert w == round(0.05 * hz) and g == 3
    k0, k1 = hz, round(1.5 * hz)  # the window drops seqs k0 … k1 − 1; tick k0 still uses seq k0 − 1
    for res in (lock, live):
        assert res.rx_seq_m[k0] == k0 - 1
    since = np.arange(k0 + 1, k1) - k0  # ticks since the last new packet
    rx_live = live.rx_seq_m[k0 + 1 : k1]
    rx_lock = lock.rx_seq_m[k0 + 1 : k1]
    if on_missing == "hold":
        assert np.all(rx_lock == k0 - 1)  # lockstep: held through the whole window
        assert np.all(rx_live[since < w] == k0 - 1) and np.all(rx_live[since >= w] == -1)
    else:
        assert np.all(rx_lock == -1)  # lockstep: zero at once
        assert np.all(rx_live[since <= g] == k0 - 1) and np.all(rx_live[since > g] == -1)
    assert np.all(live.v_m[k0 + 1 : k1][rx_live == -1] == 0.0)
    assert live.rx_seq_m[k1 + 1] == k1 and lock.rx_seq_m[k1 + 1] == k1  # packets are back
    assert live.live_rules and not lock.live_rules


@pytest.mark.live
def test_a_run_that_blows_up_says_so() -> None:
    """b·dt/M far above 2: the sampled coupling is unstable and the state overflows. The summary says
    when it stopped being finite (not "ACTIVE", which NaN energies once read as), and ``teleop sim``
    exits 1 with a one-line reason."""
    from teleop.scenarios import path as scenario_path
    from teleop.shared.core.config import load_scenario
    from tests.cli_util import teleop

    s = load_scenario(scenario_path("paper_loss2"), ["control.b=3000", "run.duration_s=5"])
    summ = summarize_sim(simulate(s))
    assert 0 < summ.diverged_t < 5 and summ.verdict().startswith("DIVERGED"), summ
    good_res = simulate(load_scenario(scenario_path("paper_loss2"), ["run.duration_s=2"]))
    good = summarize_sim(good_res)
    assert good.diverged_t == -1.0 and good.verdict() == "passive"
    unknown = summarize(good_res.t, good_res.q_m, good_res.q_s, np.full(good_res.t.size, np.nan), 0.0, 1, 0, 0)
    assert unknown.verdict() == "channel energy unknown (no finite E_ch in the log)"  # it said "passive"
    r = teleop("sim", "paper_loss2", "--set", "control.b=3000", "--duration", "5")
    assert r.returncode == 1 and "DIVERGED" in r.stdout, r.stdout
    assert r.stderr.strip().splitlines() == [r.stderr.strip()] and "diverged at t =" in r.stderr, r.stderr


@pytest.mark.parametrize("stiffness", [500.0, 10_000.0])
def test_a_stiff_spring_decays_as_the_continuous_system(stiffness: float) -> None:
    """The slave alone (every packet lost) on an undamped spring is damped only by its local coupling,
    c = K b/(K + b): its energy decays as exp(−c t) (0.6 /s here), whatever the stiffness. The spring
    is physics, evaluated inside the integration; held over each tick instead (as it once was), it
    gained energy every tick: E(5 s)/E(0) ≈ 3·10⁹ at k = 10⁴ N/m and 1 kHz."""
    from teleop.scenarios import path as scenario_path
    from teleop.shared.core.config import load_scenario

    sets = [f"environment.stiffness={stiffness}", "environment.damping=0", "environment.mass=0",
            "channel.loss.model='bernoulli'", "channel.loss.p=1.0", "run.duration_s=5", "slave.q0=[0.01]",
            "control.lam=0"]  # fmt: skip
    s = load_scenario(scenario_path("sim_offset"), sets)
    r = simulate(s)
    energy = 0.5 * r.qd_s[:, 0] ** 2 + 0.5 * stiffness * r.q_s[:, 0] ** 2
    c = s.control.k_s * s.control.b / (s.control.k_s + s.control.b)
    assert energy[-1] / energy[0] == pytest.approx(np.exp(-c * 5.0), rel=0.1)


@pytest.mark.parametrize("robot", ["mass", "planar2r"])
def test_reported_environment_force_includes_its_inertia(robot: str) -> None:
    """F_e = k (x − x₀) + c ẋ + m ẍ (the msd environment of the config): the logged force is the whole
    force between slave and environment, its mass term too (a review found it missing: 39 % of the
    peak in sim_pulse). ẍ is checked against the finite difference of the logged task velocity, which
    agrees with the tick-start acceleration to O(dt)."""
    from teleop.shared.core import robots

    env: dict[str, Any] = {"kind": "msd", "mass": 0.4, "damping": 0.5, "stiffness": 2.0}
    edits: dict[str, Any] = {
        "run": {"duration_s": 4.0, "rate_hz": 2000},
        "operator": {"kind": "sine", "amplitude": 1.0, "frequency_hz": 0.5},
    }
    if robot == "planar2r":
        edits |= {k: v for k, v in ARMS.items() if k in ("robot", "master", "slave")}
        env["position"] = [1.0, 1.0]
    else:
        env["position"] = [0.2]
    res = run(edits | {"environment": env})
    p = robots.params(res.scenario.slave.robot)
    xd = np.array([robots.task_velocity(p, q, qd) for q, qd in zip(res.q_s, res.qd_s, strict=True)])
    x = res.x_s
    xdd = np.diff(xd, axis=0) * res.scenario.run.rate_hz  # mean over each tick
    spring_damper = env["stiffness"] * (x - np.array(env["position"])) + env["damping"] * xd
    inertia = env["mass"] * xdd
    got = res.f_e[:-1] - spring_damper[:-1]
    assert np.abs(inertia).max() > 0.05  # the term is there to be checked
    assert np.abs(got - inertia).max() < 0.02 * np.abs(inertia).max(), np.abs(got - inertia).max()
