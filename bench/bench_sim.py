"""Benchmark of the offline simulator and its MCAP log (not part of the test suite).

    python bench/bench_sim.py [--repeats 5] [--duration 60] [--baseline REV] [--quick] [--out PATH]

Measured on the shipped scenario ``paper_loss2`` (1 kHz, 1-DOF ``mass``, ``--duration`` seconds) and on
the same scenario with the ``planar2r`` robot; each number is the median of ``--repeats`` runs, with
min and max:

- steps/s without logging: ``simulate()`` end to end, and the compiled closed loop alone (the kernel
  ``simulate`` runs: ``kernels.loop_mass`` / ``kernels.loop_2r``, or ``sim._loop`` in older trees;
  timed by wrapping it; its arguments are the runtime arrays ``simulate`` passes);
- the floor (``bench/sim_floor.py``: a plain compiled loop of the same 1-DOF law, RK4, pulse loss, no
  allocation) on the same scenario in the same repeat, and the simulator's speed as a ratio to it;
- batch simulation (``batch.simulate_many``): 64 1-DOF scenarios that differ in loss rate and b, in one
  call, serial and on all cores, in scenario-steps/s (skipped in trees without it);
- 1-DOF with the full log: simulate, encode (``simlog.encode_log``), write (``mcaplog.write_bulk``),
  their sum, and steps/s of the whole;
- the per-message reference writer (``simlog.write_log_stream``, mcap's ``Writer.add_message`` for
  every message) on the same run, and the bulk/stream ratio with a Mann–Whitney p-value;
- ``teleop sim paper_loss2 --log … --duration D`` as a subprocess: the user's wall time, interpreter
  start, imports and numba cache load included.

``--baseline REV`` runs the same measurements on an older commit (extracted with ``git archive`` into
a temporary directory; the repository is not touched) in alternating worker processes, both trees
with their own fresh numba cache, and reports the ratios with p-values. Trees without the bulk
writer are measured through their ``write_log`` (encode timed separately, write = the rest).

The machine is shared: the load average before and after is recorded; measure when ``uptime`` is low
and prefer the side-by-side ratios of ``--baseline`` to absolute numbers. Results go to
``bench/results/sim.json`` and a table to stdout. ``--quick`` (tiny runs, one repeat, no file unless
``--out``) only checks that the script works.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import importlib
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
RESULTS = HERE / "results"
SCENARIO = REPO / "teleop" / "scenarios" / "paper_loss2.toml"
PLANAR2R = ['robot.model="planar2r"', "robot.gravity=9.81", "master.q0=[0.3, 0.6]", "slave.q0=[0.5, 0.9]"]
TARGETS = {
    "mass_nolog.steps_per_s": (">=", 2_000_000.0),
    "mass_nolog.vs_floor": (">=", 1.0 / 7.0),
    "planar2r_nolog.steps_per_s": (">=", 500_000.0),
    "batch.scenario_steps_per_s": (">=", 20_000_000.0),
    "mass_log.total_s": ("<", 1.0),  # 60 s at 1 kHz with its full log, end to end in process
}
BATCH_SCENARIOS = 64

# name → (unit, what, higher is better)
METRICS: dict[str, tuple[str, str, bool]] = {
    "mass_nolog.steps_per_s": ("steps/s", "1-DOF, simulate(), no log", True),
    "mass_nolog.loop_steps_per_s": ("steps/s", "1-DOF, compiled loop alone", True),
    "mass_nolog.loop_us_per_tick": ("µs", "1-DOF, compiled loop per tick", False),
    "mass_nolog.floor_steps_per_s": ("steps/s", "1-DOF, the floor: a plain compiled loop (sim_floor.py)", True),
    "mass_nolog.vs_floor": ("ratio", "1-DOF, simulate() / the floor, same repeat", True),
    "mass_nolog.loop_vs_floor": ("ratio", "1-DOF, compiled loop alone / the floor, same repeat", True),
    "planar2r_nolog.steps_per_s": ("steps/s", "planar2r, simulate(), no log", True),
    "planar2r_nolog.loop_steps_per_s": ("steps/s", "planar2r, compiled loop alone", True),
    "planar2r_nolog.loop_us_per_tick": ("µs", "planar2r, compiled loop per tick", False),
    "batch.scenario_steps_per_s": ("steps/s", f"batch of {BATCH_SCENARIOS} 1-DOF scenarios, all cores", True),
    "batch_serial.scenario_steps_per_s": ("steps/s", f"batch of {BATCH_SCENARIOS} 1-DOF scenarios, one core", True),
    "batch.vs_floor": ("ratio", "batch, all cores / the floor (one core), same repeat", True),
    "mass_log.simulate_s": ("s", "1-DOF + full log: simulate", False),
    "mass_log.encode_s": ("s", "1-DOF + full log: encode payloads", False),
    "mass_log.write_s": ("s", "1-DOF + full log: write MCAP", False),
    "mass_log.total_s": ("s", "1-DOF + full log: total", False),
    "mass_log.steps_per_s": ("steps/s", "1-DOF + full log", True),
    "mass_log.sliced_encode_write_s": ("s", "1-DOF + full log: encode + write in slices (write_log)", False),
    "mass_log.messages": ("msgs", "messages in the log", True),
    "mass_log.file_mb": ("MB", "log file size", False),
    "stream_log.write_s": ("s", "per-message writer (encode + write)", False),
    "cli.wall_s": ("s", "teleop sim … --log (subprocess)", False),
}


# ---------------------------------------------------------------- statistics


def _u_distribution(m: int, n: int) -> list[int]:
    """Number of arrangements of m + n distinct values giving each Mann–Whitney U = 0 … m·n."""
    table: dict[tuple[int, int], list[int]] = {}
    for i in range(m + 1):
        for j in range(n + 1):
            if i == 0 or j == 0:
                table[i, j] = [1] + [0] * (i * j)
                continue
            a, b = table[i - 1, j], table[i, j - 1]
            out = [0] * (i * j + 1)
            for u, c in enumerate(a):  # the largest value is from the first sample: it beats all j
                out[u + j] += c
            for u, c in enumerate(b):
                out[u] += c
            table[i, j] = out
    return table[m, n]


def mann_whitney_p(a: Sequence[float], b: Sequence[float]) -> float:
    """Two-sided p-value of the Mann–Whitney U test of samples a and b: exact for small samples
    without ties, else the normal approximation with tie correction."""
    m, n = len(a), len(b)
    if m == 0 or n == 0:
        return math.nan
    pooled = sorted([(x, 0) for x in a] + [(x, 1) for x in b])
    ranks = [0.0] * len(pooled)
    i, ties = 0, []
    while i < len(pooled):
        j = i
        while j + 1 < len(pooled) and pooled[j + 1][0] == pooled[i][0]:
            j += 1
        for k in range(i, j + 1):
            ranks[k] = (i + j) / 2 + 1
        ties.append(j - i + 1)
        i = j + 1
    u = sum(r for r, (_, s) in zip(ranks, pooled, strict=True) if s == 0) - m * (m + 1) / 2
    if all(t == 1 for t in ties) and m <= 25 and n <= 25:
        dist = _u_distribution(m, n)
        total = sum(dist)
        lo = sum(dist[: int(u) + 1]) / total
        hi = sum(dist[int(u) :]) / total
        return min(1.0, 2 * min(lo, hi))
    mu = m * n / 2
    n_all = m + n
    var = m * n / 12 * ((n_all + 1) - sum(t**3 - t for t in ties) / (n_all * (n_all - 1)))
    if var <= 0:
        return 1.0
    z = (abs(u - mu) - 0.5) / math.sqrt(var)
    return min(1.0, math.erfc(max(z, 0.0) / math.sqrt(2)))


def _describe(samples: list[float]) -> dict[str, Any]:
    return {"median": statistics.median(samples), "min": min(samples), "max": max(samples), "samples": samples}


# ---------------------------------------------------------------- one repeat (in the tree on sys.path)


def _timed_loop(sim: Any) -> list[tuple[float, float]]:
    """Wrap the compiled loops simulate() looks up at call time (``sim._loop``, and the kernels of
    ``kernels`` where the tree has them) to time the compiled loop alone (one record per call)."""
    record: list[tuple[float, float]] = []
    with contextlib.suppress(ImportError):  # before the wrapping: it binds the kernels themselves
        importlib.import_module("teleop.shared.core.batch")
    targets: list[tuple[Any, str]] = [(sim, "_loop")]
    try:
        kernels = importlib.import_module("teleop.shared.core.kernels")
        targets += [(kernels, "loop_mass"), (kernels, "loop_2r")]
    except ImportError:
        pass
    for mod, name in targets:
        fn = getattr(mod, name)
        inner = getattr(fn, "__wrapped_by_bench__", fn)

        def timed(*args: Any, inner: Any = inner) -> Any:
            t0, c0 = time.perf_counter(), time.thread_time()
            out = inner(*args)
            record.append((time.perf_counter() - t0, time.thread_time() - c0))
            return out

        timed.__wrapped_by_bench__ = inner  # type: ignore[attr-defined]
        setattr(mod, name, timed)
    return record


def _batch(duration_s: float, parallel: bool) -> float | None:
    """Scenario-steps/s of ``batch.simulate_many`` over BATCH_SCENARIOS 1-DOF scenarios that differ in
    loss rate and b (None in a tree without it)."""
    try:
        batch = importlib.import_module("teleop.shared.core.batch")
    except ImportError:
        return None
    from teleop.shared.core.config import load_scenario

    scenarios = [
        load_scenario(SCENARIO, [f"run.duration_s={duration_s}", f"channel.loss.rate={0.005 + 0.0005 * i:.5f}",
                                 f"control.b={1.0 + 0.01 * i:.3f}"])
        for i in range(BATCH_SCENARIOS)
    ]  # fmt: skip
    t0 = time.perf_counter()
    batch.simulate_many(scenarios, parallel=parallel)
    return sum(s.run.n_ticks for s in scenarios) / (time.perf_counter() - t0)


def measure_once(duration_s: float, tmp: Path, stream: bool, cli: bool) -> dict[str, float]:
    """One sample of every metric, with whatever ``shared`` is importable."""
    from teleop.shared.core import sim
    from teleop.shared.core.config import load_scenario
    from teleop.shared.log import simlog

    out: dict[str, float] = {}
    record = _timed_loop(sim)
    base = [f"run.duration_s={duration_s}"]
    for key, overrides in (("mass_nolog", base), ("planar2r_nolog", base + PLANAR2R)):
        s = load_scenario(SCENARIO, overrides)
        record.clear()
        t0 = time.perf_counter()
        sim.simulate(s)
        wall = time.perf_counter() - t0
        n = s.run.n_ticks
        out[f"{key}.steps_per_s"] = n / wall
        loop_s = sum(wall_s for wall_s, _cpu_s in record)  # simulate() calls it once per slice of ticks
        out[f"{key}.loop_steps_per_s"] = n / loop_s
        out[f"{key}.loop_us_per_tick"] = loop_s / n * 1e6
    # The floor on the 1-DOF scenario, in this repeat: the ratios compare runs under the same load.
    if str(HERE) not in sys.path:  # sim_floor.py sits beside this script (also when it is imported)
        sys.path.insert(0, str(HERE))
    from sim_floor import floor_steps_per_s

    floor = floor_steps_per_s(load_scenario(SCENARIO, base))
    out["mass_nolog.floor_steps_per_s"] = floor
    out["mass_nolog.vs_floor"] = out["mass_nolog.steps_per_s"] / floor
    out["mass_nolog.loop_vs_floor"] = out["mass_nolog.loop_steps_per_s"] / floor
    for key, parallel in (("batch", True), ("batch_serial", False)):
        rate = _batch(duration_s, parallel)
        if rate is not None:
            out[f"{key}.scenario_steps_per_s"] = rate
    if "batch.scenario_steps_per_s" in out:
        out["batch.vs_floor"] = out["batch.scenario_steps_per_s"] / floor

    s = load_scenario(SCENARIO, base)
    path = tmp / "bench.mcap"
    t0 = time.perf_counter()
    res = sim.simulate(s)
    t1 = time.perf_counter()
    if hasattr(simlog, "encode_log"):
        from teleop.shared.log.mcaplog import write_bulk

        batch = simlog.encode_log(res, "sim")
        t2 = time.perf_counter()
        n_msgs = write_bulk(
            path, batch.topics, batch.channel, batch.log_time_ns, batch.publish_time_ns, batch.payloads,
            chunk_size=simlog.CHUNK_SIZE, metadata={"source": "teleop sim", "scenario": str(SCENARIO)},
        )  # fmt: skip
        del batch
        t3 = time.perf_counter()
    else:  # an older tree: write_log encodes as it writes; time its encoding alone, write = the rest
        n_msgs = sum(1 for _ in simlog._iter_messages(res, "sim"))
        t2 = time.perf_counter()
        simlog.write_log(res, path)
        t3 = time.perf_counter() - (t2 - t1)  # minus the encoding it repeated
    if hasattr(simlog, "SLICE_TICKS"):  # what `teleop sim --log` runs: encode and write a slice at a time
        t4 = time.perf_counter()
        simlog.write_log(res, path)
        out["mass_log.sliced_encode_write_s"] = time.perf_counter() - t4
    out["mass_log.simulate_s"] = t1 - t0
    out["mass_log.encode_s"] = t2 - t1
    out["mass_log.write_s"] = t3 - t2
    out["mass_log.total_s"] = t3 - t0
    out["mass_log.steps_per_s"] = s.run.n_ticks / (t3 - t0)
    out["mass_log.messages"] = float(n_msgs)
    out["mass_log.file_mb"] = path.stat().st_size / 1e6
    if stream:
        writer = getattr(simlog, "write_log_stream", None) or simlog.write_log
        t0 = time.perf_counter()
        writer(res, path)
        out["stream_log.write_s"] = time.perf_counter() - t0
    path.unlink()
    if cli:
        t0 = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "teleop.cli", "sim", str(SCENARIO), "--log", str(path), "--duration",
             str(duration_s)],
            check=True, stdout=subprocess.DEVNULL, start_new_session=True,
        )  # fmt: skip
        out["cli.wall_s"] = time.perf_counter() - t0
        path.unlink()
    return out


def _warm_up(tmp: Path) -> None:
    """Load (or compile) the numba cache and touch every code path once."""
    measure_once(0.2, tmp, stream=True, cli=False)


# ---------------------------------------------------------------- drivers


def _host() -> dict[str, Any]:
    versions = {}
    for mod in ("numpy", "numba", "msgspec", "mcap", "zstandard"):
        try:
            versions[mod] = importlib.import_module(mod).__version__
        except (ImportError, AttributeError):
            versions[mod] = None
    cpu = ""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    return {"python": platform.python_version(), "nproc": os.cpu_count(), "cpu": cpu, "versions": versions}


def _git(*args: str) -> str:
    try:
        return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return ""


def run_in_process(args: argparse.Namespace) -> dict[str, list[float]]:
    samples: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        _warm_up(tmp)
        for i in range(args.repeats):
            one = measure_once(args.duration, tmp, stream=not args.no_stream, cli=not args.no_cli)
            for k, v in one.items():
                samples.setdefault(k, []).append(v)
            print(f"  repeat {i + 1}/{args.repeats}: {one['mass_log.total_s']:.2f} s with the log", file=sys.stderr)
    return samples


def _worker_env(tree: Path, cache: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(tree) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["NUMBA_CACHE_DIR"] = str(cache)
    return env


def _worker(tree: Path, cache: Path, tmp: Path, args: argparse.Namespace, warm: bool) -> dict[str, float]:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--duration", str(args.duration),
           "--tmp", str(tmp)]  # fmt: skip
    if warm:
        cmd.append("--warm-up-only")
    if args.no_stream:
        cmd.append("--no-stream")
    if args.no_cli:
        cmd.append("--no-cli")
    proc = subprocess.run(cmd, cwd=tree, env=_worker_env(tree, cache), capture_output=True, text=True,
                          start_new_session=True)  # fmt: skip
    if proc.returncode != 0:
        raise SystemExit(f"worker in {tree} failed:\n{proc.stderr[-3000:]}")
    result: dict[str, float] = json.loads(proc.stdout.strip().splitlines()[-1])
    return result


def run_against_baseline(args: argparse.Namespace) -> tuple[dict[str, list[float]], dict[str, list[float]], str]:
    rev = _git("rev-parse", "--short", args.baseline)
    if not rev:
        raise SystemExit(f"--baseline {args.baseline}: not a revision of {REPO}")
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        old = root / "baseline"
        old.mkdir()
        archive = subprocess.run(["git", "archive", rev], cwd=REPO, capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(old)], input=archive, check=True)
        trees = {"current": REPO, "baseline": old}
        caches = {k: root / f"numba-{k}" for k in trees}
        tmps = {k: root / f"tmp-{k}" for k in trees}
        for k in trees:
            tmps[k].mkdir()
            print(f"  warming up {k} (fresh numba cache: compiles once)", file=sys.stderr)
            _worker(trees[k], caches[k], tmps[k], args, warm=True)
        samples: dict[str, dict[str, list[float]]] = {k: {} for k in trees}
        for i in range(args.repeats):
            for k in trees if i % 2 == 0 else reversed(list(trees)):
                for name, v in _worker(trees[k], caches[k], tmps[k], args, warm=False).items():
                    samples[k].setdefault(name, []).append(v)
            print(f"  repeat {i + 1}/{args.repeats} done", file=sys.stderr)
    return samples["current"], samples["baseline"], rev


def _fmt(v: float, unit: str) -> str:
    if unit == "steps/s":
        return f"{v:,.0f}"
    if unit == "msgs":
        return f"{v:,.0f}"
    if unit == "ratio":
        return f"{v:.3f}"
    return f"{v:.3g}" if abs(v) < 10 else f"{v:,.1f}"


def _table(metrics: dict[str, Any], comparisons: dict[str, Any], baseline: dict[str, Any] | None) -> str:
    lines = []
    head = f"{'metric':<34} {'unit':>7} {'median':>12} {'min':>12} {'max':>12}"
    if baseline:
        head += f" {'baseline':>12} {'speed-up':>9} {'p':>7}"
    lines.append(head)
    lines.append("-" * len(head))
    for name, (unit, _what, _hib) in METRICS.items():
        if name not in metrics:
            continue
        m = metrics[name]
        row = (
            f"{name:<34} {unit:>7} {_fmt(m['median'], unit):>12} {_fmt(m['min'], unit):>12} {_fmt(m['max'], unit):>12}"
        )
        if baseline and name in baseline:
            c = comparisons.get(name, {})
            row += f" {_fmt(baseline[name]['median'], unit):>12} {c.get('speedup', math.nan):>8.2f}x"
            row += f" {c.get('p_value', math.nan):>7.3f}"
        lines.append(row)
    return "\n".join(lines)


def markdown(result: dict[str, Any]) -> str:
    """The before/after results table, as markdown (from a results file written with --baseline)."""
    base = result.get("baseline", {}).get("metrics", {})
    rows = ["| what | unit | before | after | speed-up | p |", "|---|---|---:|---:|---:|---:|"]
    for name, m in result["metrics"].items():
        unit, what, _hib = METRICS[name]
        c = result["comparisons"].get(name, {})
        before = _fmt(base[name]["median"], unit) if name in base else ""
        speedup = f"{c['speedup']:.2f}×" if "speedup" in c else ""
        p = f"{c['p_value']:.3f}" if "p_value" in c else ""
        rows.append(f"| {what} (`{name}`) | {unit} | {before} | {_fmt(m['median'], unit)} | {speedup} | {p} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--repeats", type=int, default=5, help="repeats per measurement (default 5)")
    p.add_argument("--duration", type=float, default=60.0, help="simulated seconds at 1 kHz (default 60)")
    p.add_argument("--baseline", metavar="REV", help="also measure this older commit, side by side")
    p.add_argument("--quick", action="store_true", help="tiny runs, one repeat: checks that the script works")
    p.add_argument("--no-stream", action="store_true", help="skip the per-message reference writer")
    p.add_argument("--no-cli", action="store_true", help="skip the `teleop sim` subprocess")
    p.add_argument("--out", type=Path, help="results file (default bench/results/sim.json; none with --quick)")
    p.add_argument(
        "--markdown", type=Path, metavar="RESULTS", help="print RESULTS (a results file) as a markdown table"
    )
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--warm-up-only", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--tmp", type=Path, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.markdown:
        print(markdown(json.loads(args.markdown.read_text())))
        return 0
    if args.quick:
        args.repeats, args.duration = 1, 0.3

    if args.worker:  # one repeat in the tree on PYTHONPATH; JSON on the last stdout line
        tmp = args.tmp or Path(tempfile.mkdtemp())
        _warm_up(tmp)
        one = {} if args.warm_up_only else measure_once(args.duration, tmp, not args.no_stream, not args.no_cli)
        print(json.dumps(one))
        return 0

    load_before = os.getloadavg()
    if load_before[0] > 0.75 * (os.cpu_count() or 1):
        print(f"warning: load average {load_before[0]:.1f} on {os.cpu_count()} cores: numbers will be noisy",
              file=sys.stderr)  # fmt: skip
    started = time.time()
    baseline_samples: dict[str, list[float]] | None = None
    rev = ""
    if args.baseline:
        samples, baseline_samples, rev = run_against_baseline(args)
    else:
        samples = run_in_process(args)
    metrics = {k: _describe(v) for k, v in samples.items()}
    comparisons: dict[str, Any] = {}
    if "stream_log.write_s" in samples:
        bulk = [e + w for e, w in zip(samples["mass_log.encode_s"], samples["mass_log.write_s"], strict=True)]
        stream = samples["stream_log.write_s"]
        comparisons["bulk_vs_stream_log"] = {
            "what": "encode + write of the same log: per-message writer time / bulk writer time",
            "speedup": statistics.median(stream) / statistics.median(bulk),
            "p_value": mann_whitney_p(bulk, stream),
            "test": "Mann-Whitney U, two-sided",
        }
    baseline_metrics = None
    if baseline_samples is not None:
        baseline_metrics = {k: _describe(v) for k, v in baseline_samples.items()}
        for name, cur in samples.items():
            if name not in baseline_samples or name not in METRICS or METRICS[name][0] in ("msgs", "MB"):
                continue
            old_m, new_m = statistics.median(baseline_samples[name]), statistics.median(cur)
            higher_is_better = METRICS[name][2]
            comparisons[name] = {
                "speedup": (new_m / old_m) if higher_is_better else (old_m / new_m),
                "p_value": mann_whitney_p(cur, baseline_samples[name]),
                "test": "Mann-Whitney U, two-sided, current vs baseline",
            }
    targets = {}
    for name, (op, limit) in TARGETS.items():
        if name in metrics and not args.quick and args.duration == 60.0:
            v = metrics[name]["median"]
            targets[f"{name} {op} {limit:g}"] = bool(v >= limit if op == ">=" else v < limit)
    result = {
        "created": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "wall_s": time.time() - started,
        "git": {"commit": _git("rev-parse", "--short", "HEAD"), "dirty": bool(_git("status", "--porcelain", "--",
                                                                                     "shared", "bench"))},
        "host": _host(),
        "load_average": {"before": list(load_before), "after": list(os.getloadavg())},
        "config": {"scenario": str(SCENARIO.relative_to(REPO)), "duration_s": args.duration, "rate_hz": 1000,
                   "repeats": args.repeats, "quick": args.quick, "planar2r_overrides": PLANAR2R},
        "metrics": {k: metrics[k] | {"unit": METRICS[k][0], "what": METRICS[k][1]} for k in METRICS if k in metrics},
        "comparisons": comparisons,
        "targets": targets,
    }  # fmt: skip
    if baseline_metrics is not None:
        result["baseline"] = {"rev": rev, "metrics": baseline_metrics}
    print(_table(metrics, comparisons, baseline_metrics))
    if "bulk_vs_stream_log" in comparisons:
        c = comparisons["bulk_vs_stream_log"]
        print(f"\nbulk vs per-message writer: {c['speedup']:.1f}x faster (p = {c['p_value']:.3g})")
    for k, ok in targets.items():
        print(f"target {k}: {'met' if ok else 'NOT met'}")
    print(f"load average before {load_before[0]:.2f}, after {os.getloadavg()[0]:.2f}")
    out = args.out if args.out is not None else (None if args.quick else RESULTS / "sim.json")
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=2) + "\n")
        print(f"results: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
