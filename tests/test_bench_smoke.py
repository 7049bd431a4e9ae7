"""bench/bench_sim.py runs (``--quick``: tiny runs, pure Python so no numba cache is needed) and
writes its results file; its Mann–Whitney p-value is right; bench/bench_tick.py times every part of
a tick and puts that arrive. No timing is asserted."""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

REPO = Path(__file__).resolve().parent.parent
BENCH = REPO / "bench" / "bench_sim.py"


def _bench_module() -> ModuleType:
    spec = importlib.util.spec_from_file_location("bench_sim", BENCH)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _run_quick(script: Path, out: Path, env: dict[str, str] | None, timeout_s: float) -> tuple[int, str, str]:
    """``script --quick --out OUT`` as a child in its own session (killed with it if it hangs):
    (exit status, stdout, stderr)."""
    proc = subprocess.Popen(
        [sys.executable, str(script), "--quick", "--out", str(out)], cwd=REPO, env=env, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    try:
        stdout, stderr = proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode, stdout, stderr


@pytest.mark.live
def test_quick_run_writes_results(tmp_path: Path) -> None:
    out = tmp_path / "sim.json"
    rc, stdout, stderr = _run_quick(BENCH, out, dict(os.environ, TELEOP_NO_JIT="1"), 120)
    assert rc == 0, stderr
    assert "mass_log.total_s" in stdout
    result = json.loads(out.read_text())
    metrics = result["metrics"]
    for name in ("mass_nolog.steps_per_s", "mass_nolog.loop_steps_per_s", "planar2r_nolog.steps_per_s",
                 "mass_log.simulate_s", "mass_log.encode_s", "mass_log.write_s", "mass_log.total_s",
                 "stream_log.write_s", "cli.wall_s"):  # fmt: skip
        assert metrics[name]["median"] > 0, name
    # 0.3 s at 1 kHz: the 7 contract topics every tick, the 3 Foxglove scene topics at 40 Hz (12 each),
    # the started/stopped events as Foxglove log lines
    assert metrics["mass_log.messages"]["median"] == 7 * 300 + 3 * 12 + 2
    assert "bulk_vs_stream_log" in result["comparisons"]
    assert result["config"]["quick"] is True


def test_mann_whitney_p() -> None:
    mw = _bench_module().mann_whitney_p
    # Fully separated samples of 5 and 5: the exact two-sided p is 2 / C(10, 5).
    assert mw([1, 2, 3, 4, 5], [6, 7, 8, 9, 10]) == pytest.approx(2 / 252)
    assert mw([6, 7, 8, 9, 10], [1, 2, 3, 4, 5]) == pytest.approx(2 / 252)
    # Interleaved samples: no evidence of a difference.
    assert mw([1, 3, 5, 7, 9], [2, 4, 6, 8, 10]) > 0.5
    # Ties use the normal approximation; still separated enough to be small.
    assert mw([1, 1, 2, 2, 3, 3] * 3, [7, 7, 8, 8, 9, 9] * 3) < 1e-3


RECORDER_BENCH = REPO / "bench" / "bench_recorder.py"


@pytest.mark.live
def test_recorder_quick_run_writes_results(tmp_path: Path) -> None:
    """bench/bench_recorder.py --quick runs Recorder.write (with and without its Foxglove topics) and
    the bare LogWriter.write on the rig's message mix and writes every field of its results file (no
    speed is asserted)."""
    out = tmp_path / "recorder.json"
    proc = subprocess.Popen(
        [sys.executable, str(RECORDER_BENCH), "--quick", "--out", str(out)], cwd=REPO, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    try:
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, stderr
    assert "recorder / floor" in stdout
    result = json.loads(out.read_text())
    metrics = result["metrics"]
    for side in ("recorder", "nofox", "floor"):
        for name in ("msgs_per_s", "us_per_msg", "median_us", "p99_us"):
            assert metrics[f"{side}.{name}"]["median"] > 0, (side, name)
    # 0.3 s at 1 kHz: 6 contract topics a tick less the relay's 2 % (6 per direction), stats at
    # 100 Hz, the first epoch, the scenario, the two sites' started events and one event at 0.25 s
    assert metrics["recorder.messages_in"]["median"] == 6 * 300 - 2 * 6 + 30 + 1 + 1 + 3
    # and the Foxglove topics the recorder derives: scene, transforms, tracking at 40 Hz, the 3 events
    assert metrics["recorder.messages_written"]["median"] == metrics["recorder.messages_in"]["median"] + 3 * 12 + 3
    assert result["comparisons"]["recorder_vs_floor"]["ratio"] > 0
    assert result["config"]["quick"] is True
    assert len(result["load_average"]["before"]) == 3


@pytest.mark.live
def test_tick_bench_quick_run_measures_every_part_and_real_puts(tmp_path: Path) -> None:
    """bench/bench_tick.py --quick: every part of the tick is timed, the floor is measured, and the puts
    it times reach their subscribers over real Zenoh sessions on loopback. No timing is asserted."""
    out = tmp_path / "tick.json"
    rc, stdout, stderr = _run_quick(REPO / "bench" / "bench_tick.py", out, None, 180)
    assert rc == 0, stderr
    result = json.loads(out.read_text())
    parts = result["tick_parts_us"]
    assert set(parts) == {"offer", "take", "force", "step", "wave_encode", "state_encode", "work"}
    assert all(v["p50_us"] > 0 and v["p99_us"] >= v["p50_us"] for v in parts.values()), parts
    assert parts["work"]["p50_us"] >= parts["step"]["p50_us"]
    assert result["floor_us_per_tick"] > 0
    puts = result["put_us"]
    assert [puts[k]["subscribers"] for k in ("0", "1", "2")] == [0, 1, 2]
    assert puts["0"]["received_fraction"] == []
    for k in ("1", "2"):  # a put that reached nobody would time nothing real
        assert all(f > 0.9 for f in puts[k]["received_fraction"]), puts[k]
    assert "work / floor" in stdout


@pytest.mark.live
def test_rig_cpu_split_tells_python_threads_from_zenohs() -> None:
    """bench_rig's CPU split, on this process: busy Python on a thread of its own counts as Python;
    Zenoh's runtime threads, sending 20 000 puts to a subscriber session, count as Zenoh."""
    import threading
    import time

    import psutil

    spec = importlib.util.spec_from_file_location("bench_rig", REPO / "bench" / "bench_rig.py")
    assert spec is not None and spec.loader is not None
    rig = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rig)
    me = {"me": psutil.Process()}

    spun, done = threading.Event(), threading.Event()

    def spin(s: float) -> None:  # then stays alive (a thread's time leaves psutil's list with it)
        end = time.thread_time() + s
        while time.thread_time() < end:
            pass
        spun.set()
        done.wait(10)

    from teleop.shared.runtime.bus import Bus
    from teleop.shared.runtime.session import BusSettings
    from tests.live_util import endpoint

    ep = endpoint()
    a = Bus(BusSettings(rig="cpu", mode="peer", connect=(), listen=(ep,)), "put")
    b = Bus(BusSettings(rig="cpu", mode="peer", connect=(ep,), listen=()), "sub")
    try:
        got = []
        b.subscribe("x", lambda s: got.append(1))
        time.sleep(0.5)
        c0, w0 = rig._cpu(me), time.monotonic()
        t = threading.Thread(target=spin, args=(0.4,))
        t.start()
        spun.wait(10)
        c1, w1 = rig._cpu(me), time.monotonic()
        done.set()
        t.join()
        for _ in range(20_000):
            a.session.put(a.key("x"), b"x" * 64)
        time.sleep(0.5)
        c2 = rig._cpu(me)
    finally:
        b.close()
        a.close()
    total, split = rig._cpu_percent(c0, c1, w1 - w0)
    busy_s = c1["me"][1] - c0["me"][1]
    assert busy_s >= 0.35, (c0, c1)  # the spinning thread's 0.4 s, as Python
    assert abs(split["me"]["python"] + split["me"]["zenoh"] - total["me"]) <= 0.2, (total, split)
    zenoh_s = (c2["me"][0] - c2["me"][1]) - (c1["me"][0] - c1["me"][1])
    assert got and zenoh_s > 0.01, (len(got), c1, c2)
