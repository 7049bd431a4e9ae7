"""The numbered scripts in examples/ run as a user would run them (``python examples/NN_….py`` in a
directory of their own) and print what the library computes: each is checked against the library
called here, or against the relations of docs/design.md, never against its own code."""

from __future__ import annotations

import ast
import math
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from teleop import scenarios
from teleop.shared.core.config import LossCfg, load_scenario
from teleop.shared.core.loss import TO_SLAVE, LossStage
from teleop.shared.core.sim import simulate
from teleop.shared.core.wave import master_coupling, slave_coupling
from teleop.shared.log.logdata import load_log

pytestmark = pytest.mark.live  # each example is a child process

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def run_example(name: str, cwd: Path, *args: str) -> str:
    """Run ``examples/NAME`` with this interpreter in ``cwd``, in a session of its own (killed by its
    process group if it outlives the timeout); assert exit 0 and an empty stderr; return stdout."""
    p = subprocess.Popen(
        [sys.executable, str(EXAMPLES / name), *args],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        out, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    assert p.returncode == 0, f"{name} exited {p.returncode}:\n{err}"
    assert err == "", err
    return out


def values(out: str) -> dict[str, float]:
    """The ``name = number`` lines of an example's output."""
    found = re.findall(r"^(\w+) = (-?[0-9.e+-]+)\b", out, flags=re.MULTILINE)
    return {k: float(v) for k, v in found}


def test_every_example_is_listed_in_the_readme() -> None:
    readme = (EXAMPLES / "README.md").read_text()
    names = sorted(p.name for p in EXAMPLES.glob("[0-9][0-9]_*.py"))
    assert names == ["01_simulate_and_plot.py", "02_one_tick_by_hand.py", "03_relay_core.py", "04_read_a_log.py"]
    for name in names:
        assert f"`{name}`" in readme, name
        assert ast.get_docstring(ast.parse((EXAMPLES / name).read_text())), f"{name} has no docstring"


def test_01_simulate_and_plot(tmp_path: Path) -> None:
    """A PNG in the working directory (the default path), and the positions the simulator computes."""
    out = run_example("01_simulate_and_plot.py", tmp_path)
    png = tmp_path / "simulate_and_plot.png"
    data = png.read_bytes()
    assert data.startswith(PNG_MAGIC) and len(data) > 20_000, len(data)
    from matplotlib.image import imread

    img = imread(png)
    assert img.shape[0] >= 400 and img.shape[1] >= 700, img.shape
    rgb = img[..., :3].reshape(-1, 3)
    blue, orange = np.array([0.12, 0.47, 0.71]), np.array([1.0, 0.50, 0.05])  # tab:blue, tab:orange
    for colour in (blue, orange):  # both curves were drawn
        assert np.sum(np.all(np.abs(rgb - colour) < 0.05, axis=1)) > 300, colour
    v = values(out)
    res = simulate(load_scenario(scenarios.path("sim_loss2"), ["run.duration_s=12.0"]))
    assert v["ticks"] == res.t.shape[0] == 12_000
    assert (v["final_q_m"], v["final_q_s"]) == pytest.approx((res.q_m[-1, 0], res.q_s[-1, 0]), rel=1e-9)
    rms = float(np.sqrt(np.mean((res.q_m - res.q_s) ** 2)))
    assert v["rms_tracking_error_m"] == pytest.approx(rms, rel=1e-9)


def test_02_one_tick_by_hand(tmp_path: Path) -> None:
    """The couplings equal the library's on the printed inputs, and the tick obeys docs/design.md §1:
    K_m = b collapses u_m to √(b/2) r_m, the port's power is (u² − v²)/2, τ_m = −λ M q̇_m − F_md,
    τ_s = −λ M q̇_s + F_sd, and a free mass under a held force moves by exactly dt q̇ + dt²/2 · a."""
    v = values(run_example("02_one_tick_by_hand.py", tmp_path))
    b, lam, dt, mass = v["b"], v["lam"], v["dt_s"], v["M"]
    u_m, f_md, _ = master_coupling(np.array([v["r_m"]]), np.array([v["v_m"]]), b, v["k_m"])
    v_s, f_sd, _ = slave_coupling(np.array([v["r_s"]]), np.array([v["u_s"]]), b, v["k_s"])
    assert v["r_m"] == pytest.approx(v["qd_m"] + lam * v["q_m"], abs=1e-12)
    assert v["r_s"] == pytest.approx(v["qd_s"] + lam * v["q_s"], abs=1e-12)
    assert (v["u_m"], v["F_md"]) == pytest.approx((u_m[0], f_md[0]), abs=1e-11)
    assert (v["v_s"], v["F_sd"]) == pytest.approx((v_s[0], f_sd[0]), abs=1e-11)
    assert v["k_m"] == b and v["u_m"] == pytest.approx(math.sqrt(b / 2) * v["r_m"], abs=1e-11)
    assert v["port_power_W"] == pytest.approx((v["u_m"] ** 2 - v["v_m"] ** 2) / 2, abs=1e-11)
    assert v["port_power_W"] == pytest.approx(v["wave_power_W"], abs=1e-11)
    assert v["tau_m"] == pytest.approx(-lam * mass * v["qd_m"] - v["F_md"], abs=1e-11)
    assert v["tau_s"] == pytest.approx(-lam * mass * v["qd_s"] + v["F_sd"], abs=1e-11)
    assert (v["u_m_sent"], v["v_s_sent"]) == pytest.approx((v["u_m"], v["v_s"]), abs=1e-11)
    a_m = (v["tau_m"] + v["f_h"]) / mass
    assert v["qd_m_next"] == pytest.approx(v["qd_m"] + dt * a_m, abs=1e-11)
    assert v["q_m_next"] == pytest.approx(v["q_m"] + dt * v["qd_m"] + 0.5 * dt**2 * a_m, abs=1e-11)
    assert v["q_s_next"] != v["q_s"]  # the spring pulls the slave back towards 0
    assert v["qd_s_next"] < 0.0


def test_03_relay_core(tmp_path: Path) -> None:
    """The packets that pass are exactly those the loss stage delivers (the simulator's decision),
    each released delay − 1 tick after it was made; the ledger holds what the drops kept."""
    out = run_example("03_relay_core.py", tmp_path)
    v = values(out)
    line = next(ln for ln in out.splitlines() if ln.startswith("passed_seqs:"))
    passed = [int(x) for x in line.split(":", 1)[1].split(",")]
    seq = np.arange(200)
    loss = LossCfg(model="pulse", apply="drop", period_s=0.1, rate=0.2)  # the example's settings
    _, delivered, _ = LossStage(loss, 0, TO_SLAVE).decide(seq, seq / 1000.0)
    assert passed == seq[delivered].tolist()
    assert passed == [s for s in range(200) if s % 100 >= 20]  # the first 20 ms of each 100 ms lost
    first = ast.literal_eval(out.splitlines()[0].split(":", 1)[1].strip())
    assert all(release == s + 4 for release, s, _ in first)  # 5 ms at 1 kHz: at the receiver on s + 5
    assert (v["delivered"], v["dropped"], v["lost"], v["in_flight"]) == (160, 40, 40, 0)
    assert (v["stale"], v["bad"]) == (1, 1)
    dropped = np.array([s for s in range(200) if s % 100 < 20]) * 0.01  # each packet's wave: 0.01·seq
    assert v["energy_J"] == pytest.approx(float(np.sum(1e-3 * dropped**2 / 2)), rel=1e-9)
    assert v["generated_J"] == 0.0  # drop mode: nothing scaled, nothing generated


def test_04_read_a_log(tmp_path: Path) -> None:
    """The log is where asked, holds every tick, and what the example read from it is the simulation."""
    log_path = tmp_path / "sub" / "run.mcap"
    log_path.parent.mkdir()
    v = values(run_example("04_read_a_log.py", tmp_path, str(log_path)))
    log = load_log(log_path)
    assert v["messages"] == sum(log.message_counts.values()) > 0
    assert v["size_bytes"] == log_path.stat().st_size
    res = simulate(load_scenario(scenarios.path("sim_loss2"), ["run.duration_s=2.0"]))
    assert v["master_states"] == res.t.shape[0] == len(log.streams["teleop/sim/master/state"])
    rms = float(np.sqrt(np.mean((res.q_m - res.q_s) ** 2)))
    assert v["rms_tracking_error_m"] == pytest.approx(rms, rel=1e-9)
    assert (v["final_delivered"], v["final_lost"]) == (res.delivered[-1], res.lost[-1])
    assert v["final_lost"] > 0  # the loss window at t = 0 is in the log
    assert v["final_energy_J"] == pytest.approx(res.energy[-1], rel=1e-9)
