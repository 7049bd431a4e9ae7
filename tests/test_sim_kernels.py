"""The simulator's specialised kernels (teleop/shared/core/kernels.py) against the generic reference
loop (``sim._loop``, built from the functions the live sites call): every per-tick array equal bit for
bit, over scenarios that cover both robot models, every environment, every loss model in both apply
modes, both on_missing policies, the live receivers' rules on and off and every operator kind; and
the batch simulator (teleop/shared/core/batch.py) against simulate() + the sweep's metrics."""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from teleop.shared.core import kernels, sim
from teleop.shared.core.batch import PointResult, simulate_many
from teleop.shared.core.config import Scenario, parse_scenario
from teleop.shared.core.sim import SimResult, simulate, simulate_reference

LOSS: dict[str, dict[str, Any]] = {
    "none": {"model": "none"},
    "pulse": {"model": "pulse", "period_s": 0.5, "rate": 0.1, "phase_s": 0.05},
    "paper": {"model": "paper", "period_s": 0.5, "rate": 0.1, "terms": 8},
    "fourier": {"model": "fourier", "period_s": 0.5, "rate": 0.1, "terms": 8},
    "fejer": {"model": "fejer", "period_s": 0.5, "rate": 0.1, "terms": 8},
    "bernoulli": {"model": "bernoulli", "p": 0.3},
    "gilbert-elliott": {"model": "gilbert-elliott", "p_gb": 0.05, "p_bg": 0.2},
}
ENVIRONMENTS: dict[str, dict[str, Any]] = {
    "free": {"kind": "free"},
    "msd": {"kind": "msd", "mass": 0.2, "damping": 1.0, "stiffness": 20.0},
    "wall": {"kind": "wall", "damping": 2.0, "stiffness": 200.0, "position": [0.3]},
}
OPERATORS = ("none", "pulse", "step", "sine", "trace")
ARRAYS = [
    "q_m",
    "qd_m",
    "r_m",
    "tau_m",
    "u_m",
    "v_m",
    "rx_seq_m",
    "f_h",
    "q_s",
    "qd_s",
    "r_s",
    "tau_s",
    "v_s",
    "u_s",
    "rx_seq_s",
    "f_e",
    "x_m",
    "x_s",
    "stored_m",
    "stored_s",
    "energy",
    "generated",
    "energy_ports",
    "delivered",
    "dropped",
    "lost",
]


def _scenario(model: str, env: str, loss: str, i: int, trace: Path) -> Scenario:
    """One scenario of the covering set: ``i`` cycles on_missing, apply, live rules' companions, the
    operator, the delay and the gains through every combination of model, environment and loss."""
    n = 1 if model == "mass" else 2
    operator = OPERATORS[i % len(OPERATORS)]
    robot: dict[str, Any] = {"model": model, "mass": 1.3}
    if model == "planar2r":
        robot |= {"l1": 0.8, "l2": 0.6, "m1": 1.1, "m2": 0.7, "gravity": 9.81 if i % 2 else 0.0}
    environment = dict(ENVIRONMENTS[env])
    if model == "planar2r" and environment["kind"] == "wall":
        environment["position"] = [1.2]
    return parse_scenario(
        {
            "run": {"duration_s": 1.5, "rate_hz": 400, "seed": i},
            "robot": robot,
            "master": {"q0": [0.1, 0.4][:n], "qd0": [0.2, -0.1][:n]},
            "slave": {"q0": [0.5, 0.9][:n]},
            "control": {"b": 1.2, "lam": 1.0, "k_m": 1.2 if i % 3 else 6.0, "k_s": 1.2 if i % 4 else 3.0},
            "operator": {
                "kind": operator,
                "amplitude": [1.5, -0.5][:n],
                "start_s": 0.2,
                "width_s": 0.4,
                "frequency_hz": 2.0,
                "file": str(trace if n == 1 else trace.with_suffix(".2.csv")) if operator == "trace" else "",
            },
            "environment": environment,
            "channel": {
                "delay_s": (0.0, 0.01, 0.05)[i % 3],
                "jitter_s": 0.01 if i % 5 == 4 else 0.0,
                "reorder": i % 10 == 9,  # half of the jittered runs let a packet overtake another
                "on_missing": "hold" if i % 2 else "zero",
                "loss": LOSS[loss] | {"apply": "drop" if (i // 2) % 2 else "scale"},
            },
            "live": {"grace_ticks": 2, "watchdog_ms": 20.0},
        }
    )


def _cases(trace: Path) -> list[tuple[str, Scenario, bool]]:
    out = []
    for i, (model, env, loss) in enumerate(itertools.product(("mass", "planar2r"), ENVIRONMENTS, LOSS)):
        s = _scenario(model, env, loss, i, trace)
        for live in (False, True):
            out.append((f"{model}-{env}-{loss}-{i}-{'live' if live else 'lockstep'}", s, live))
    return out


@pytest.fixture(scope="module")
def trace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("trace")
    (d / "hand.csv").write_text("0.0,0.0\n0.3,1.0\n0.9,-0.5\n1.2,0.0\n")
    (d / "hand.2.csv").write_text("0.0,0.0,0.0\n0.3,1.0,0.5\n0.9,-0.5,0.2\n1.2,0.0,0.0\n")
    return d / "hand.csv"


def _equal(a: SimResult, b: SimResult) -> list[str]:
    """The names of the arrays that differ (NaN equal to NaN: a diverged run diverges the same way)."""
    return [k for k in ARRAYS if not np.array_equal(getattr(a, k), getattr(b, k), equal_nan=True)]


def test_the_kernels_equal_the_reference_loop_bit_for_bit(trace: Path) -> None:
    """Every combination of model × environment × loss model, each with both receiver rules; the
    other settings (apply, on_missing, operator, delay, jitter, reordering, K ≠ b, gravity) cycle
    through them."""
    cases = _cases(trace)
    seen = {(s.master.robot.model, s.channel.on_missing, s.channel.loss.apply, s.operator.kind) for _, s, _ in cases}
    assert {m for m, *_ in seen} == {"mass", "planar2r"}
    assert {o for *_, o in seen} == set(OPERATORS)
    assert {(h, a) for _, h, a, _ in seen} == {(h, a) for h in ("zero", "hold") for a in ("scale", "drop")}
    jittered = {s.channel.reorder for _, s, _ in cases if s.channel.jitter_s > 0}
    assert jittered == {False, True}  # jitter in FIFO order and with reordering
    bad = []
    for name, s, live in cases:
        fast, ref = simulate(s, live_rules=live), simulate_reference(s, live_rules=live)
        assert np.isfinite(ref.q_m).all() and np.abs(ref.q_s).max() > 0.0, name  # a run that moves
        diff = _equal(fast, ref)
        if diff:
            bad.append(f"{name}: {diff}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("model", ["mass", "planar2r"])
def test_simulate_runs_the_specialised_kernel(model: str, trace: Path) -> None:
    """simulate() picks the model's kernel, not the generic loop (else the test above compares the
    reference with itself)."""
    s = _scenario(model, "msd", "pulse", 1, trace)
    pm, ps = (sim.robots.params(x.robot) for x in (s.master, s.slave))
    want = kernels.loop_mass if model == "mass" else kernels.loop_2r
    assert sim.loop_kernel(pm, ps) is want
    assert sim.loop_kernel(pm, ps, reference=True) is sim._loop


def test_a_rounding_level_difference_is_seen(trace: Path) -> None:
    """The comparison is strict enough to catch a reordered operation: a relative change of 1e-13 in
    one tick's F_h (about what another rounding order gives) leaves the runs equal to 1e-9 but not
    bit for bit."""
    s = _scenario("mass", "msd", "pulse", 1, trace)
    ref = simulate_reference(s)
    f_h = ref.f_h.copy()
    f_h[len(f_h) // 3, 0] *= 1.0 + 1e-13
    nudged = simulate_reference(s, operator_force=f_h)
    assert np.allclose(ref.q_m, nudged.q_m, rtol=1e-9, atol=0.0)
    assert "q_m" in _equal(ref, nudged)


def _sweep_row(res: SimResult) -> dict[str, Any]:
    from teleop.analysis.sweep import point_metrics

    return point_metrics(res, SETTLE_AFTER_S, SETTLE_BAND)


def _batch_row(p: PointResult) -> dict[str, Any]:
    from teleop.analysis.sweep import metrics_row

    return metrics_row(p)


SETTLE_AFTER_S, SETTLE_BAND = 0.3, 0.1


def _same(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """The keys whose values differ (NaN equal to NaN)."""
    bad = []
    for k in a:
        x, y = a[k], b[k]
        if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
            continue
        if x != y or type(x) is not type(y):
            bad.append(f"{k}: {x!r} != {y!r}")
    return bad


@pytest.mark.parametrize("model", ["mass", "planar2r"])
@pytest.mark.parametrize("parallel", [False, True])
def test_simulate_many_equals_simulate_and_the_sweep_metrics(model: str, parallel: bool, trace: Path) -> None:
    """A batch of one model's scenarios (every environment and loss model, with the other settings
    cycling as above) gives, per scenario, exactly the row the sweep computes from simulate()."""
    cases = [s for i, (env, loss) in enumerate(itertools.product(ENVIRONMENTS, LOSS))
             for s in [_scenario(model, env, loss, i, trace)]]  # fmt: skip
    cases += cases[:3]  # repeated settings share their prepared channel and force
    for live in (False, True):
        got = simulate_many(cases, parallel=parallel, live_rules=live, settle_after_s=SETTLE_AFTER_S,
                            settle_band=SETTLE_BAND)  # fmt: skip
        assert len(got) == len(cases)
        bad = []
        for k, (s, p) in enumerate(zip(cases, got, strict=True)):
            diff = _same(_sweep_row(simulate(s, live_rules=live)), _batch_row(p))
            if diff:
                bad.append(f"scenario {k} ({s.environment.kind}, {s.channel.loss.model}, live {live}): {diff}")
        assert not bad, "\n".join(bad)


def _edited(res: SimResult, **arrays: tuple[tuple[int, int], float]) -> SimResult:
    """``res`` with single values replaced: name=((tick, joint), value); 1-D arrays ignore the joint."""
    changes = {}
    for name, (at, value) in arrays.items():
        a = getattr(res, name).copy()
        a[at if a.ndim == 2 else at[0]] = value
        changes[name] = a
    return dataclasses.replace(res, **changes)


@pytest.mark.parametrize(
    "edit",
    [
        {},
        {"q_m": ((500, 0), math.nan)},  # a NaN error after t_in + settle_after_s: no max, no settling
        {"q_s": ((100, 0), math.nan)},  # a NaN before the windows: the maxima from them stay finite
        {"q_m": ((450, 0), math.inf)},  # +inf: the maximum, diverged, no settling time
        {"qd_s": ((300, 0), 99.0)},  # outside the live sites' bounds before any divergence
        {"energy": ((200, 0), math.nan), "f_e": ((400, 0), math.nan)},  # NaN minimum and force maximum
        {"energy": ((0, 0), -0.0), "f_e": ((250, 0), 0.0)},  # a signed zero first; a tick off contact
    ],
    ids=["clean", "nan-late", "nan-early", "inf", "out-of-bounds", "nan-energy-force", "zeros"],
)
@pytest.mark.parametrize("band", [SETTLE_BAND, 0.9])
def test_the_batch_metrics_follow_numpy_on_edge_values(edit: dict[str, Any], band: float, trace: Path) -> None:
    """The compiled metrics of :func:`simulate_many` on a run whose arrays hold NaN, ±inf, a value
    outside the live bounds or a signed zero give the row the sweep's numpy code computes (valid
    scenarios do not diverge within the covering set's 1.5 s, so these values are written in)."""
    from teleop.analysis.sweep import point_metrics
    from teleop.shared.core import batch

    s = _scenario("mass", "msd", "none", 1, trace)
    res = _edited(simulate(s), **edit)
    n = res.q_m.shape[0]
    out = np.empty(len(batch._COLUMNS))
    err, work, work_c = np.empty(n), np.empty(n), np.empty(n)
    batch._metrics(
        s.run.dt_s, res.q_m, res.qd_m, res.q_s, res.qd_s, np.ascontiguousarray(res.f_h), res.f_e, res.energy,
        res.generated, res.delivered, res.dropped, res.lost, s.live.q_max, s.live.qd_max, SETTLE_AFTER_S, band,
        True, err, work, work_c, out,
    )  # fmt: skip
    want = point_metrics(res, SETTLE_AFTER_S, band)
    assert not _same(want, _batch_row(batch._point(s, out, n, s.run.dt_s)))
    if edit == {} and band == 0.9:
        assert math.isfinite(want["settling_time_s"])  # the settling search found a tick


def test_simulate_many_refuses_a_mixed_batch(trace: Path) -> None:
    a = _scenario("mass", "free", "none", 0, trace)
    b = _scenario("planar2r", "free", "none", 0, trace)
    with pytest.raises(ValueError, match=r"scenario 1 .* a batch needs them equal"):
        simulate_many([a, b])
    assert simulate_many([]) == []
