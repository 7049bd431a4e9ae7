"""Benchmark of ``teleop sweep`` (not part of the test suite).

    python bench/bench_sweep.py [--points 24] [--duration 60] [--quick] [--out PATH]

Points per second of one sweep over ``channel.loss.rate`` of the shipped ``paper_loss2`` (1-DOF
``mass``, 1 kHz, ``--duration`` simulated seconds per point), measured three ways in the same run:

- ``teleop sweep`` on the local cores (its default ``--jobs``);
- ``teleop sweep --dask`` on a cluster this script starts on 127.0.0.1 (``dask scheduler`` and two
  ``dask worker --nthreads 1`` processes, ended by PID), as the test suite's cluster;
- ``teleop sim`` run point by point in a loop (one process per point, ``--set`` of the row).

Each figure is the whole command's wall time (interpreter start, imports, numba cache load included)
and, for the sweeps, also the run phase alone (``points_per_s`` of ``sweep.json``). The local and
Dask tables are compared row by row. The machine is shared: the load average before and after is
recorded. Results go to ``bench/results/sweep.json``; ``--quick`` (6 points of 2 s, no file unless
``--out``) only checks that the script works.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
RESULTS = HERE / "results"
BIN = REPO / ".venv" / "bin"
TELEOP = str(BIN / "teleop")
DASK = str(BIN / "dask")


def _run(argv: list[str], timeout_s: float = 3600.0) -> tuple[float, subprocess.CompletedProcess[str]]:
    t0 = time.perf_counter()
    p = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=timeout_s, start_new_session=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(argv[:3])} … failed ({p.returncode}):\n{p.stderr[-3000:]}")
    return wall, p


def _sweep_args(n: int, duration_s: float) -> list[str]:
    return ["sweep", "paper_loss2", "--set", f"run.duration_s={duration_s}",
            "--grid", f"channel.loss.rate=0.01:0.3:{n}", "--no-plot", "--quiet"]  # fmt: skip


def _rows(out: Path) -> list[dict[str, Any]]:
    import pyarrow.parquet as pq

    rows: list[dict[str, Any]] = pq.read_table(out / "results.parquet").to_pylist()
    return rows


def _same_rows(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> bool:
    def eq(x: Any, y: Any) -> bool:
        return bool(x == y) or (isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y))

    return len(a) == len(b) and all(ra.keys() == rb.keys() and all(eq(ra[k], rb[k]) for k in ra) for ra, rb in
                                    zip(a, b, strict=True))  # fmt: skip


def _sweep(argv: list[str], out: Path, n: int) -> dict[str, Any]:
    wall, _ = _run([TELEOP, *argv, "--out", str(out)])
    meta = json.loads((out / "sweep.json").read_text())
    return {
        "wall_s": wall,
        "points_per_s": n / wall,
        "run_points_per_s": meta["points_per_s"],
        "runner": meta["runner"],
    }


class Cluster:
    """A Dask scheduler and workers on 127.0.0.1, ended by PID."""

    def __init__(self, workers: int, log_dir: Path) -> None:
        from teleop.shared.runtime.ports import free_port

        self.address = f"tcp://127.0.0.1:{free_port()}"
        port = self.address.rsplit(":", 1)[1]
        self.procs: list[subprocess.Popen[bytes]] = []
        self.log_dir = log_dir
        self._start([DASK, "scheduler", "--host", "127.0.0.1", "--port", port, "--no-dashboard"], "scheduler")
        for i in range(workers):
            self._start([DASK, "worker", self.address, "--no-nanny", "--nthreads", "1", "--host", "127.0.0.1",
                         "--no-dashboard", "--memory-limit", "0", "--name", f"w{i}"], f"w{i}")  # fmt: skip
        from distributed import Client

        with Client(self.address, timeout="30s") as c:
            c.wait_for_workers(workers, timeout=120)

    def _start(self, argv: list[str], name: str) -> None:
        log = open(self.log_dir / f"{name}.log", "wb")  # noqa: SIM115 - the child holds it
        self.procs.append(subprocess.Popen(argv, cwd=REPO, stdout=log, stderr=log, start_new_session=True))
        log.close()

    def close(self) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                os.kill(p.pid, signal.SIGTERM)
        deadline = time.monotonic() + 20
        for p in reversed(self.procs):
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--points", type=int, default=24, help="points of the sweep (default 24)")
    p.add_argument("--duration", type=float, default=60.0, help="simulated seconds per point at 1 kHz (default 60)")
    p.add_argument("--quick", action="store_true", help="6 points of 2 s: checks that the script works")
    p.add_argument("--out", type=Path, help="results file (default bench/results/sweep.json; none with --quick)")
    args = p.parse_args(argv)
    if args.quick:
        args.points, args.duration = 6, 2.0
    n = args.points
    load_before = os.getloadavg()
    started = time.time()
    result: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        print(f"local sweep of {n} points …", file=sys.stderr)
        result["local"] = _sweep(_sweep_args(n, args.duration), tmp / "local", n)
        print("dask cluster (1 scheduler, 2 workers) …", file=sys.stderr)
        cluster = Cluster(2, tmp)
        try:
            dask_argv = [*_sweep_args(n, args.duration), "--dask", cluster.address]
            result["dask"] = _sweep(dask_argv, tmp / "dask", n)
        finally:
            cluster.close()
        result["dask"]["identical_to_local"] = _same_rows(_rows(tmp / "local"), _rows(tmp / "dask"))
        print(f"teleop sim, point by point ({n} processes) …", file=sys.stderr)
        t0 = time.perf_counter()
        for row in _rows(tmp / "local"):
            _run([TELEOP, "sim", "paper_loss2", *[a for o in row["overrides"] for a in ("--set", o)], "--json"])
        loop = time.perf_counter() - t0
        result["sim_loop"] = {"wall_s": loop, "points_per_s": n / loop}
    for k in ("local", "dask"):
        result[k]["speedup_vs_sim_loop"] = result[k]["points_per_s"] / result["sim_loop"]["points_per_s"]
    doc = {
        "created": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "wall_s": time.time() - started,
        "host": {"nproc": os.cpu_count(), "python": sys.version.split()[0]},
        "load_average": {"before": list(load_before), "after": list(os.getloadavg())},
        "config": {
            "scenario": "paper_loss2",
            "points": n,
            "duration_s": args.duration,
            "rate_hz": 1000,
            "grid": f"channel.loss.rate=0.01:0.3:{n}",
            "quick": args.quick,
        },
        "results": result,
    }
    print(f"{'how':<22} {'wall s':>8} {'points/s':>9} {'run only':>9} {'× sim loop':>10}")
    for k in ("local", "dask", "sim_loop"):
        r = result[k]
        run_only = f"{r['run_points_per_s']:.3g}" if r.get("run_points_per_s") else ""
        speed = f"{r['speedup_vs_sim_loop']:.2f}" if "speedup_vs_sim_loop" in r else ""
        print(f"{k:<22} {r['wall_s']:>8.2f} {r['points_per_s']:>9.3g} {run_only:>9} {speed:>10}")
    print(f"dask table identical to local: {result['dask']['identical_to_local']}")
    print(f"load average before {load_before[0]:.2f}, after {os.getloadavg()[0]:.2f}")
    out = args.out if args.out is not None else (None if args.quick else RESULTS / "sweep.json")
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(doc, indent=2) + "\n")
        print(f"results: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
