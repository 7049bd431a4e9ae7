"""``teleop sweep``: grid syntax, Latin hypercube, the metrics on constructed signals, rows that
``teleop sim`` reproduces, bad grids, Ctrl-C and --resume, figures, and a real Dask cluster on
loopback (a scheduler and two workers started here, one killed mid-sweep)."""

from __future__ import annotations

import contextlib
import json
import math
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest
from hypothesis import given
from hypothesis import strategies as st

from teleop.analysis import sweep as sw
from teleop.analysis.sweep_plot import passivity_edges
from teleop.scenarios import path as scenario_path
from teleop.shared.core.config import ConfigError, load_scenario
from teleop.shared.runtime.ports import free_port
from tests.cli_util import ROOT, TELEOP, teleop, teleop_main
from tests.live_util import Proc

GRID_3x4 = ["--grid", "channel.loss.rate=0.02:0.2:3", "--grid", "channel.loss.period_s=0.5,1,2,4"]
SHORT = ["--set", "run.duration_s=20"]
DASK = str(ROOT / ".venv" / "bin" / "dask")


def table(d: Path) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = pq.read_table(d / "results.parquet").to_pylist()
    return rows


def same(a: Any, b: Any) -> bool:
    """Equal, NaN equal to NaN."""
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return bool(a == b)


def assert_same_table(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> None:
    assert len(a) == len(b)
    for ra, rb in zip(a, b, strict=True):
        assert ra.keys() == rb.keys()
        bad = [k for k in ra if not same(ra[k], rb[k])]
        assert not bad, f"point {ra['point']}: {[(k, ra[k], rb[k]) for k in bad]}"


# ---------------------------------------------------------------- grid syntax


def test_range_list_and_single_value() -> None:
    ax = sw.parse_axis("channel.loss.rate=0:1:11")
    assert ax.key == "channel.loss.rate"
    assert ax.values[3] == 0.3 and len(ax.values) == 11  # not linspace's 0.30000000000000004
    assert sw.parse_axis("channel.loss.terms=5:50:10").values == (5, 10, 15, 20, 25, 30, 35, 40, 45, 50)
    assert sw.parse_axis("control.b=1:100:3:log").values == (1.0, 10.0, 100.0)
    assert sw.parse_axis("channel.loss.period_s=0.5,1,2").values == (0.5, 1.0, 2.0)  # one column type
    assert sw.parse_axis("channel.loss.model=pulse,fejer,fourier").values == ("pulse", "fejer", "fourier")
    assert sw.parse_axis("slave.q0=[0.1],[0.5]").values == ([0.1], [0.5])
    assert sw.parse_axis("run.seed=7").values == (7,)
    assert sw.parse_axis("control.b=0.5:5", sampling=True).continuous


@pytest.mark.parametrize(
    ("spec", "words"),
    [
        ("channel.loss.rate=", "no values"),
        ("channel.loss.rate=0.1:0.2:0", "empty range"),
        ("channel.loss.rate=0.1:0.2:-3", "empty range"),
        ("channel.loss.rate=0.1:0.2:2.5", "whole count"),
        ("channel.loss.rate=0.1:0.2", "needs a count"),
        ("channel.loss.rate=0.1,,0.2", "empty item"),
        ("channel.loss.rate=0.1,0.1", "listed twice"),
        ("control.b=0:10:3:log", "log range"),
        ("channel.loss.rate=0.1:0.2:1", "n ≥ 2"),
    ],
)
def test_bad_axis_is_one_error_naming_the_key(spec: str, words: str) -> None:
    with pytest.raises(ConfigError) as e:
        sw.parse_axis(spec)
    assert str(e.value).startswith(spec.partition("=")[0] + ":") and words in str(e.value)


@given(
    st.one_of(
        st.floats(allow_nan=False, allow_infinity=False),
        st.integers(-(2**63), 2**63 - 1),
        st.booleans(),
        st.text(min_size=1, max_size=12).filter(lambda s: "\n" not in s and "\r" not in s),
        st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=1, max_size=3),
    )
)
def test_set_text_reads_back_as_the_same_value(v: Any) -> None:
    text = sw.format_value(v)
    assert " " not in text or isinstance(v, str)
    back = sw.parse_value(text)
    assert back == v and type(back) is type(v)


def test_latin_hypercube_has_one_sample_per_stratum() -> None:
    u = sw.lhs_unit(50, 3, seed=4)
    for d in range(3):
        assert sorted(np.floor(u[:, d] * 50).astype(int)) == list(range(50))
    assert not np.array_equal(u, sw.lhs_unit(50, 3, seed=5))
    assert np.array_equal(u, sw.lhs_unit(50, 3, seed=4))
    rnd = np.random.default_rng(4).random((50, 3))  # plain random sampling is not stratified
    assert any(sorted(np.floor(rnd[:, d] * 50).astype(int)) != list(range(50)) for d in range(3))


def test_samples_of_a_range_and_a_list() -> None:
    axes = [sw.parse_axis("control.b=0.5:5", sampling=True), sw.parse_axis("channel.loss.model=pulse,fejer")]
    pts = sw.lhs_points(axes, 40, seed=1, base_sets=["run.duration_s=2"])
    assert len(pts) == 40
    b = np.array([p.values["control.b"] for p in pts])
    assert b.min() >= 0.5 and b.max() <= 5 and sorted(np.floor((b - 0.5) / 4.5 * 40).astype(int)) == list(range(40))
    assert sum(p.values["channel.loss.model"] == "pulse" for p in pts) == 20
    assert pts[0].overrides[0] == "run.duration_s=2"


def test_chunks_amortise_and_balance() -> None:
    pts = sw.grid_points([sw.parse_axis("control.b=1:100:100")])
    sizes = [len(c) for c in sw.chunk_points(pts, [60_000] * 100, workers=2)]
    assert sum(sizes) == 100 and max(sizes) == 13  # 4 chunks per worker at least: ⌈100 / 8⌉
    sizes = [len(c) for c in sw.chunk_points(pts, [600_000] * 100, workers=2)]
    assert max(sizes) == 1  # a long point is a task of its own
    assert [len(c) for c in sw.chunk_points(pts, [1] * 100, workers=2, size=30)] == [30, 30, 30, 10]


# ---------------------------------------------------------------- metrics on constructed signals


def test_settling_time_of_an_exponential() -> None:
    dt, tau = 1e-3, 0.7
    t = np.arange(0, 10, dt)
    e = np.where(t < 2.0, 0.5, 0.5 * np.exp(-(t - 2.0) / tau))
    ts = sw.settling_time_s(t, e, 2.0, 0.05)
    assert ts == pytest.approx(tau * math.log(20), abs=2 * dt)  # e = 5 % of its peak at τ ln 20
    assert sw.settling_time_s(t, e, 2.0, 0.01) == pytest.approx(tau * math.log(100), abs=2 * dt)
    spiked = e.copy()
    spiked[-1] = 0.4  # back out of the band at the last tick: never settled
    assert math.isnan(sw.settling_time_s(t, spiked, 2.0, 0.05))
    late = e.copy()
    late[8000] = 0.4  # out once at t = 8 s: settled only after it
    assert sw.settling_time_s(t, late, 2.0, 0.05) == pytest.approx(6.0 + dt, abs=dt / 2)
    assert sw.settling_time_s(t, np.zeros_like(t), 1.0, 0.05) == 0.0


def test_error_after_settling_is_over_the_window_only() -> None:
    t = np.arange(0, 10, 0.01)
    e = np.where(t < 6.0, 3.0, 0.0)
    e[t >= 8.0] = 2.0
    rms, mx = sw.window_error(t, e, 6.0)
    assert rms == pytest.approx(math.sqrt(4.0 * 0.5)) and mx == 2.0
    assert all(math.isnan(x) for x in sw.window_error(t, e, 11.0))


def test_input_end_of_a_pulse_a_step_and_no_operator() -> None:
    t = np.arange(0, 5, 0.001)
    pulse = ((t >= 1.0) & (t < 2.0)).astype(float)[:, None]
    assert sw.input_end_s(t, pulse) == pytest.approx(2.0)
    step = (t >= 1.0).astype(float)[:, None]
    assert sw.input_end_s(t, step) == pytest.approx(1.0)
    assert sw.input_end_s(t, np.zeros((len(t), 1))) == 0.0


def test_force_tracking_over_contact_ticks() -> None:
    n = 1000
    f_e = np.zeros((n, 1))
    f_e[500:] = 2.0
    f_h = np.full((n, 1), 1.5)
    rms, mx, frac = sw.force_tracking(f_h, f_e)
    assert rms == pytest.approx(0.5) and mx == pytest.approx(0.5) and frac == 0.5  # free ticks not counted
    rms, mx, frac = sw.force_tracking(f_h, np.zeros((n, 1)))
    assert math.isnan(rms) and math.isnan(mx) and frac == 0.0


def test_passivity_boundary_runs_between_passive_and_active_cells() -> None:
    passive = np.array([[1, 1, 0], [1, 0, 0], [-1, 0, 0]], dtype=np.int8)  # [y, x]
    segs = set(passivity_edges(passive))
    assert segs == {
        ((1.5, -0.5), (1.5, 0.5)),  # between (0,1) and (0,2)
        ((0.5, 0.5), (0.5, 1.5)),  # between (1,0) and (1,1)
        ((0.5, 0.5), (1.5, 0.5)),  # between (0,1) and (1,1)
    }  # and none next to the empty cell (2, 0)
    assert passivity_edges(np.ones((3, 3), dtype=np.int8)) == []


# ---------------------------------------------------------------- the CLI: rows that teleop sim reproduces


@pytest.fixture(scope="module")
def grid_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sweep") / "grid"
    r = teleop("sweep", "paper_loss2", *SHORT, *GRID_3x4, "--out", str(out), "--jobs", "2")
    assert r.returncode == 0, r.stderr
    assert "12/12 points" in r.stderr  # progress on stderr
    return out


@pytest.mark.live
def test_twelve_rows_equal_teleop_sim_of_their_overrides(grid_dir: Path) -> None:
    rows = table(grid_dir)
    assert len(rows) == 12
    assert {(r["channel.loss.rate"], r["channel.loss.period_s"]) for r in rows} == {
        (a, p) for a in (0.02, 0.11, 0.2) for p in (0.5, 1.0, 2.0, 4.0)
    }
    assert all(r["seed"] == 0 and r["ticks"] == 20_000 for r in rows)
    summary_keys = ["rms_error", "max_error", "final_error", "energy_min", "energy_final", "generated", "delivered",
                    "dropped", "drop_fraction", "lost", "lost_fraction", "diverged_t"]  # fmt: skip
    for r in rows:
        sets = [a for o in r["overrides"] for a in ("--set", o)]
        sim = teleop_main("sim", "paper_loss2", *sets, "--json")  # in process: no start per row
        assert sim.returncode == 0, sim.stderr
        d = json.loads(sim.stdout)
        for k in summary_keys:
            assert same(float(d[k]), float(r[k])), (r["point"], k, d[k], r[k])
    r = rows[5]
    text = teleop_main("sim", "paper_loss2", *[a for o in r["overrides"] for a in ("--set", o)]).stdout
    assert f"rms {r['rms_error']:.4g}  max {r['max_error']:.4g}  final {r['final_error']:.4g}" in text
    assert f"min {r['energy_min']:.4g}  final {r['energy_final']:.4g}  ({r['verdict_text']})" in text
    # the sweep's own metrics come from the same run of the same overrides
    from teleop.shared.core.sim import simulate

    res = simulate(load_scenario(scenario_path("paper_loss2"), list(r["overrides"])))
    mine = sw.point_metrics(res, 5.0, 0.05)
    assert all(same(mine[k], r[k]) for k in sw.METRICS)
    assert r["input_end_s"] == pytest.approx(2.0)  # the pulse of paper_loss2 ends at 2 s


@pytest.mark.live
def test_csv_holds_the_same_rows(grid_dir: Path) -> None:
    rows = table(grid_dir)
    csv = pacsv.read_csv(grid_dir / "results.csv").to_pylist()
    assert [c["point"] for c in csv] == [r["point"] for r in rows]
    for c, r in zip(csv, rows, strict=True):
        assert c["overrides"] == " ".join(r["overrides"])
        assert same(c["rms_error"], r["rms_error"]) and c["verdict"] == r["verdict"]


@pytest.mark.live
def test_plot_redraws_from_the_table(grid_dir: Path) -> None:
    fig = grid_dir / "figures" / "heatmaps.png"
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    fig.unlink()
    r = teleop("sweep", "--plot", str(grid_dir))
    assert r.returncode == 0, r.stderr
    assert fig.is_file() and str(fig) in r.stdout


@pytest.mark.live
def test_one_and_three_axes_draw_lines_and_panels(tmp_path: Path) -> None:
    one = teleop("sweep", "paper_loss2", "--set", "run.duration_s=3", "--grid", "control.b=0.5,1,2",
                 "--out", str(tmp_path / "one"), "--jobs", "1")  # fmt: skip
    assert one.returncode == 0, one.stderr
    assert (tmp_path / "one" / "figures" / "lines.png").is_file()
    three = teleop("sweep", "forms_fourier", "--set", "run.duration_s=3", "--grid", "channel.loss.rate=0.1,0.3",
                   "--grid", "channel.loss.period_s=1,2", "--grid", "channel.loss.model=fejer,fourier",
                   "--out", str(tmp_path / "three"), "--jobs", "1")  # fmt: skip
    assert three.returncode == 0, three.stderr
    assert (tmp_path / "three" / "figures" / "panels_rms_error.png").is_file()
    rows = table(tmp_path / "three")
    assert {r["verdict"] for r in rows if r["channel.loss.model"] == "fejer"} == {"passive"}
    assert all(r["generated"] > 0 for r in rows if r["channel.loss.model"] == "fourier")  # |L| > 1


# ---------------------------------------------------------------- bad grids: one line, before any work


@pytest.mark.live
@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--grid", "channel.loss.bogus=1,2"], "channel.loss.bogus: unknown key"),
        (["--grid", "channel.loss.rate=0.1:0.3:0"], "channel.loss.rate: --grid '0.1:0.3:0': an empty range"),
        (["--grid", "channel.loss.rate=0.1,0.5,1.5"], "channel.loss.rate: must be in [0, 1), got 1.5 (point 3 of 3"),
        (
            ["--grid", "control.b=1:2:101", "--grid", "control.lam=1:2:101"],
            "10,201 points: more than 10,000; add --yes",
        ),
        (["--grid", "control.b=1,2", "--grid", "control.b=3"], "control.b: --grid: swept twice"),
        (["--grid", "control.b=1,2", "--set", "control.b=3"], "control.b: both --set and --grid"),
        (["--grid", "channel.loss.p=0.1,0.2"], "channel.loss.p: is not used by loss model 'pulse'"),
        (["--grid", "control.b=1:2"], "a range needs a count"),
    ],
)
def test_bad_grid_is_one_line_before_any_work(tmp_path: Path, args: list[str], words: str) -> None:
    out = tmp_path / "out"
    r = teleop("sweep", "paper_loss2", *args, "--out", str(out), timeout=60)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("teleop sweep: error: ") and words in lines[0], r.stderr
    assert not out.exists()  # nothing was started (the directory is made after validation)


@pytest.mark.live
def test_huge_grid_runs_with_yes_only_up_to_the_hard_limit(tmp_path: Path) -> None:
    r = teleop("sweep", "paper_loss2", "--grid", "control.b=1:2:1000", "--grid", "control.lam=1:2:1000",
               "--grid", "run.seed=0:99:100", "--yes", "--out", str(tmp_path / "o"), timeout=60)  # fmt: skip
    assert r.returncode == 2 and "100,000,000 points: more than 10,000,000, even with --yes" in r.stderr


# ---------------------------------------------------------------- Ctrl-C keeps finished chunks; --resume


def _wait_parts(out: Path, proc: subprocess.Popen[str], timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        if any((out / "parts").glob("part-*.parquet")):
            return
        time.sleep(0.05)
    raise AssertionError(f"no finished chunk in {out} (rc {proc.poll()})")


@pytest.mark.live
def test_ctrl_c_keeps_finished_points_and_resume_runs_the_rest(tmp_path: Path) -> None:
    out = tmp_path / "resume"
    args = ["sweep", "paper_loss2", "--set", "run.duration_s=300", "--grid", "channel.loss.rate=0.01:0.3:40",
            "--out", str(out), "--jobs", "2", "--chunk", "1"]  # fmt: skip
    p = subprocess.Popen([TELEOP, *args], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)  # fmt: skip
    try:
        _wait_parts(out, p)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("teleop sweep: interrupted: ") and "of 40 points kept" in last, err
    kept = int(last.split("interrupted: ")[1].split(" ")[0])
    parts = sw.read_parts(out)
    assert len(parts) == kept and 0 < kept < 40
    assert not (out / "results.parquet").exists()

    again = teleop("sweep", *args[1:])
    assert again.returncode == 2 and "already holds a sweep; add --resume" in again.stderr

    r = teleop("sweep", *args[1:], "--resume")
    assert r.returncode == 0, r.stderr
    assert f"{kept} of 40 points already in" in r.stderr
    rows = table(out)
    assert [x["point"] for x in rows] == list(range(40))
    assert len(sw.read_parts(out)) == 40  # the kept points were not run again
    by_key = {tuple(x["overrides"]): x for x in rows}
    for old in parts:
        assert_same_table([by_key[tuple(old["overrides"])]], [old])

    other = teleop("sweep", *args[1:], "--resume", "--settle-band", "0.1")
    assert other.returncode == 2 and "other metric settings" in other.stderr


# ---------------------------------------------------------------- a real Dask cluster on loopback


@pytest.fixture
def dask_cluster(tmp_path: Path) -> Iterator[tuple[str, list[Proc]]]:
    """``dask scheduler`` and two ``dask worker`` processes (no nanny: the worker is the process
    started here) on 127.0.0.1, free ports; all ended by PID."""
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = [Proc("scheduler", [DASK, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                  tmp_path)]  # fmt: skip
    try:
        for name in ("wA", "wB"):
            procs.append(
                Proc(
                    name,
                    [
                        DASK,
                        "worker",
                        address,
                        "--name",
                        name,
                        "--no-nanny",
                        "--nthreads",
                        "1",
                        "--host",
                        "127.0.0.1",
                        "--no-dashboard",
                        "--memory-limit",
                        "0",
                    ],
                    tmp_path,
                )
            )
        from distributed import Client

        with Client(address, timeout="30s") as c:
            c.wait_for_workers(2, timeout=60)
        yield address, procs
    finally:
        for p in reversed(procs):
            p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 5  # then SIGKILL: nothing of a worker or scheduler needs keeping
        for p in reversed(procs):
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(max(0.1, deadline - time.monotonic()))
            p.kill_group()


@pytest.mark.live
def test_dask_cluster_gives_the_identical_table(grid_dir: Path, dask_cluster: tuple[str, list[Proc]]) -> None:
    address, _ = dask_cluster
    out = grid_dir.parent / "dask"
    r = teleop("sweep", "paper_loss2", *SHORT, *GRID_3x4, "--out", str(out), "--dask", address)
    assert r.returncode == 0, r.stderr
    assert f"dask {address}" in r.stdout
    assert_same_table(table(out), table(grid_dir))


@pytest.mark.live
def test_killing_a_worker_mid_sweep_still_completes_it(tmp_path: Path, dask_cluster: tuple[str, list[Proc]]) -> None:
    address, procs = dask_cluster
    grid = ["--set", "run.duration_s=300", "--grid", "channel.loss.rate=0.01:0.3:8", "--grid",
            "channel.loss.model=pulse,fejer,fourier"]  # fmt: skip
    local = teleop("sweep", "paper_loss2", *grid, "--out", str(tmp_path / "local"), "--jobs", "2", "--no-plot")
    assert local.returncode == 0, local.stderr
    out = tmp_path / "dask"
    p = subprocess.Popen([TELEOP, "sweep", "paper_loss2", *grid, "--out", str(out), "--dask", address, "--chunk", "1",
                          "--no-plot"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)  # fmt: skip
    try:
        _wait_parts(out, p)
        assert p.poll() is None and len(sw.read_parts(out)) < 24  # mid-sweep
        victim = procs[1]
        victim.send_signal(signal.SIGKILL)
        assert victim.wait(10) == -signal.SIGKILL
        _, err = p.communicate(timeout=180)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 0, err
    assert_same_table(table(out), table(tmp_path / "local"))
