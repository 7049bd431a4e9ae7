"""``teleop figures``: the real command writes every figure as a non-trivial PNG, and the shipped
figure scenarios are what docs/figures.md says they are and behave as it says (docs/design.md §3)."""

from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from teleop.cli.figures import FIGURES
from teleop.scenarios import DIR
from teleop.shared.core.config import load_raw, load_scenario
from teleop.shared.core.loss import loss_form
from teleop.shared.core.sim import SimResult, simulate
from tests.cli_util import teleop as run_teleop

ALL = ["sim1", "sim2", "sim3", "sim4", "sim5", "sim6", "sim7", "forms", "maps_forms", "maps_loss"]


def teleop(*args: str, timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
    return run_teleop(*args, timeout=timeout)


def assert_real_png(path: Path) -> None:
    from matplotlib.image import imread

    assert path.is_file() and path.stat().st_size > 20_000, path
    img = imread(path)[..., :3]
    assert img.shape[0] > 400 and img.shape[1] > 600
    assert float(img.std()) > 0.05
    ink = np.any(img < 0.85, axis=-1).mean()
    assert 0.02 < ink < 0.6, (path, ink)


@pytest.mark.live
def test_every_figure_quick(tmp_path: Path) -> None:
    """The default set (no --only) is all ten; --quick only shortens the runs (and the maps' grids)."""
    r = teleop("figures", "--out", str(tmp_path / "figs"), "--quick")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (tmp_path / "figs").iterdir()) == sorted(f"{n}.png" for n in ALL)
    for n in ALL:
        assert_real_png(tmp_path / "figs" / f"{n}.png")
        assert f"{n}.png" in r.stdout
    assert [f.name for f in FIGURES] == ALL


@pytest.mark.live
def test_one_full_figure_and_bad_names(tmp_path: Path) -> None:
    r = teleop("figures", "--out", str(tmp_path), "--only", "sim4")
    assert r.returncode == 0, r.stderr
    assert [p.name for p in tmp_path.iterdir()] == ["sim4.png"]
    assert_real_png(tmp_path / "sim4.png")
    r = teleop("figures", "--out", str(tmp_path), "--only", "sim4,sim9")
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "teleop figures: error: --only: unknown figure sim9 (figures: " + ", ".join(ALL) + ")"
    ]


# ---------------------------------------------------------------- the scenario files


def _strip(raw: dict[str, Any], *paths: str) -> dict[str, Any]:
    """The document without its prose and without the given dotted keys."""
    out = {k: v for k, v in raw.items() if k not in ("title", "description")}
    for p in paths:
        *parents, last = p.split(".")
        node = out
        for part in parents:
            node[part] = dict(node[part])
            node = node[part]
        node.pop(last)
    return out


def test_figure_scenarios_exist_and_name_their_choices() -> None:
    names = {n for f in FIGURES for n in f.scenarios}
    assert names == {"sim_pulse", "sim_offset", "sim_loss2", "sim_loss5", "sim_waves"} | {
        f"forms_{f}" for f in ("pulse", "paper", "fourier", "fejer")
    }
    for n in names:
        s = load_scenario(DIR / f"{n}.toml")
        assert s.title and "Our choices" in s.description, n
        assert (s.control.b, s.master.robot.mass, s.channel.loss.period_s) == (1.2, 1.0, 10.0)  # the paper's
        assert s.environment.kind == "msd" and s.environment.mass > 0  # a mass-spring-damper
    assert load_scenario(DIR / "sim_pulse.toml").master.q0 == load_scenario(DIR / "sim_pulse.toml").slave.q0


def test_tracking_scenarios_differ_only_in_the_loss_rate() -> None:
    raws = {n: load_raw(DIR / f"{n}.toml") for n in ("sim_offset", "sim_loss2", "sim_loss5")}
    assert [r["channel"]["loss"]["rate"] for r in raws.values()] == [0.0, 0.02, 0.05]
    base = _strip(raws["sim_offset"], "channel.loss.rate")
    assert all(_strip(r, "channel.loss.rate") == base for r in raws.values())


def test_forms_scenarios_differ_only_in_the_model() -> None:
    forms = ("pulse", "paper", "fourier", "fejer")
    raws = {f: load_raw(DIR / f"forms_{f}.toml") for f in forms}
    assert [r["channel"]["loss"]["model"] for r in raws.values()] == list(forms)
    base = _strip(raws["pulse"], "channel.loss.model")
    assert all(_strip(r, "channel.loss.model") == base for r in raws.values())
    # ... and are the waves scenario at α/T = 0.02.
    waves = _strip(load_raw(DIR / "sim_waves.toml"), "channel.loss.model", "channel.loss.rate")
    assert _strip(raws["pulse"], "channel.loss.model", "channel.loss.rate") == waves
    assert raws["pulse"]["channel"]["loss"]["rate"] == 0.02


# ---------------------------------------------------------------- what docs/figures.md says they show


@pytest.fixture(scope="module")
def runs() -> dict[str, SimResult]:
    names = ["sim_pulse", "sim_offset", "sim_loss2", "sim_loss5", "sim_waves"]
    names += [f"forms_{f}" for f in ("pulse", "paper", "fourier", "fejer")]
    return {n: simulate(load_scenario(DIR / f"{n}.toml")) for n in names}


def test_pulse_every_signal_damps_out(runs: dict[str, SimResult]) -> None:
    r = runs["sim_pulse"]
    for sig in (r.q_m, r.q_s, r.qd_m, r.qd_s, r.u_m, r.v_s, r.f_e):
        peak = np.abs(sig).max()
        assert peak > 0.01 and np.abs(sig[-1]).max() < 0.03 * peak
    stored = r.stored_m + r.stored_s
    assert stored[-1] < 1e-3 * stored.max()
    assert r.energy.min() >= -1e-12 and r.generated[-1] == 0.0
    # The loss window (2.0–2.2 s) meets the robots in motion: the channel absorbs energy there.
    w = (r.t >= 2.001) & (r.t < 2.2)  # the first tick still uses the packet sent just before
    assert np.all(r.u_s[w] == 0.0) and np.abs(r.u_m[w]).min() > 0.1


def test_tracking_worse_with_more_loss_and_recovers(runs: dict[str, SimResult]) -> None:
    rms = []
    for n in ("sim_offset", "sim_loss2", "sim_loss5"):
        r = runs[n]
        e = np.abs(r.q_m - r.q_s)[:, 0]
        rms.append(float(np.sqrt(np.mean(e**2))))
        assert e[0] == 0.5 and e[-1] < 0.01
        assert r.energy.min() >= -1e-12
    assert rms[0] < rms[1] < rms[2]
    assert rms == pytest.approx([0.109, 0.114, 0.118], abs=5e-4)  # the numbers in the scenario descriptions


def test_waves_cut_in_every_window(runs: dict[str, SimResult]) -> None:
    r = runs["sim_waves"]
    for k in range(4):
        w = (r.t >= 10.0 * k + 0.001) & (r.t < 10.0 * k + 0.5)
        assert np.all(r.u_s[w] == 0.0) and np.all(r.v_m[w] == 0.0)
        if k:
            assert np.abs(r.u_m[w]).max() > 0.1  # something was there to cut
    # Outside the windows the slave uses the master's wave of the tick before, unchanged (L = 1).
    sent_outside = np.mod(r.t[:-1], 10.0) > 0.5 + 1e-9
    assert np.array_equal(r.u_s[1:][sent_outside], r.u_m[:-1][sent_outside])


def test_forms_energy(runs: dict[str, SimResult]) -> None:
    res = {f: runs[f"forms_{f}"] for f in ("pulse", "paper", "fourier", "fejer")}
    for f, r in res.items():
        assert r.energy.min() >= -1e-12, f  # every run stays passive overall
        assert (r.generated[-1] > 0.01) == (f == "fourier"), f
    tau = np.linspace(0, 10, 20001)
    paper = loss_form("paper", tau, 10.0, 0.02, 20)
    assert abs(paper.mean()) < 0.01 and np.abs(paper).max() < 1  # passes nothing on average
    assert loss_form("fourier", tau, 10.0, 0.02, 20).max() > 1.1
    fejer = loss_form("fejer", tau, 10.0, 0.02, 20)
    assert fejer.min() >= 0 and fejer.max() <= 1
    err = {f: float(np.sqrt(np.mean((r.q_m - r.q_s) ** 2))) for f, r in res.items()}
    assert err["paper"] > 1.3 * err["pulse"]  # the printed series destroys transparency
    assert res["paper"].energy[-1] > 10 * res["pulse"].energy[-1]  # ... by absorbing what it should pass


# ---------------------------------------------------------------- the maps (teleop/analysis/figure_maps.py)


def _cells(rows: list[dict[str, Any]]) -> dict[tuple[float, float], dict[str, Any]]:
    return {(r["x"], r["y"]): r for r in rows}


def test_forms_map_builder_on_a_tiny_grid() -> None:
    """Two cells of maps_forms (10 s runs): the first window at T/2 meets a moving system; ``pulse`` and
    ``fejer`` stay passive with nothing generated, ``fourier``'s overshoot generates energy before the
    first window and E_ch goes negative (active); more loss, larger tracking error (every form)."""
    from teleop.analysis.figure_maps import MAPS, map_rows

    rows = map_rows(MAPS["maps_forms"], x=(0.05, 0.3), y=(2.0,), base=("run.duration_s=10.0",))
    assert list(rows) == ["pulse", "fejer", "fourier"]
    for form, rs in rows.items():
        c = _cells(rs)
        assert sorted(c) == [(0.05, 2.0), (0.3, 2.0)], form
        assert "channel.loss.phase_s=1.0" in c[0.05, 2.0]["overrides"]
        assert c[0.3, 2.0]["rms_error"] > c[0.05, 2.0]["rms_error"], form
        for r in rs:
            if form == "fourier":
                assert r["generated"] > 1e-3 and r["energy_min"] < -1e-6 and r["verdict"] == "active", r
            else:
                assert r["generated"] == 0.0 and r["passive"] and r["energy_min"] >= -1e-12, (form, r)


def test_loss_map_builder_on_a_tiny_grid() -> None:
    """Two cells of maps_loss per model: the x axis is the fraction of packets lost (Gilbert–Elliott's
    p_gb chosen for a bad-state share π), loss in {0, 1} keeps the channel passive, and losing 30 % of
    the packets tracks worse than losing none."""
    from teleop.analysis.figure_maps import MAPS, ge_p_gb, map_rows

    assert ge_p_gb(0.3) / (ge_p_gb(0.3) + 0.2) == pytest.approx(0.3)
    rows = map_rows(MAPS["maps_loss"], x=(0.0, 0.3), y=(0.05,), base=("run.duration_s=10.0",))
    assert list(rows) == ["bernoulli", "gilbert-elliott"]
    for model, rs in rows.items():
        c = _cells(rs)
        assert c[0.0, 0.05]["lost_fraction"] == 0.0
        assert c[0.3, 0.05]["lost_fraction"] == pytest.approx(0.3, abs=0.05 if model == "bernoulli" else 0.1), model
        assert c[0.3, 0.05]["rms_error"] > c[0.0, 0.05]["rms_error"], model
        assert all(r["passive"] and r["generated"] == 0.0 for r in rs), model
        assert "channel.delay_s=0.05" in c[0.3, 0.05]["overrides"]
