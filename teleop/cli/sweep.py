"""``teleop sweep SCENARIO --grid KEY=VALUES ... --out DIR`` and ``teleop sweep --plot DIR``."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

from teleop.cli.rig_args import number

EXAMPLE = "channel.loss.rate=0.01:0.3:12"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Run a scenario at every point of a grid (or a list, or a Latin-hypercube sample) of scenario "
        "fields and write one row of metrics per point (Parquet and CSV) and figures. See docs/sweep.md."
    )
    p.add_argument("scenario", nargs="?", help="scenario TOML file, or the name of a shipped one (e.g. paper_loss2)")
    p.add_argument(
        "--grid",
        metavar="KEY=VALUES",
        action="append",
        default=[],
        help=f"a swept field: a:b:n (n values from a to b; a:b:n:log geometric), a list v1,v2,... or one value, "
        f"e.g. --grid {EXAMPLE} (repeatable: the grid is every combination)",
    )
    p.add_argument(
        "--set", metavar="KEY=VALUE", action="append", default=[], help="a field fixed for every point (repeatable)"
    )
    p.add_argument("--points", metavar="FILE.csv", help="the points as rows of a CSV file whose header names the keys")
    p.add_argument(
        "--samples",
        type=number(1, 1e9, integer=True),
        metavar="N",
        help="N Latin-hypercube samples of the --grid axes instead of the grid (a:b is then a continuous range)",
    )
    p.add_argument("--seed", type=number(0, 2**32 - 1, integer=True), default=0, help="seed of --samples (default 0)")
    p.add_argument("--out", metavar="DIR", help="output directory: results.parquet, results.csv, figures/, parts/")
    p.add_argument("--resume", action="store_true", help="continue the sweep in DIR: skip the points it already holds")
    p.add_argument("--yes", action="store_true", help="run a sweep of more than 10,000 points")
    p.add_argument(
        "--jobs",
        type=number(1, 4096, integer=True),
        metavar="N",
        help="local worker processes (default: the cores this process may use)",
    )
    p.add_argument("--dask", metavar="tcp://SCHEDULER:8786", help="run the points on this Dask cluster instead")
    p.add_argument(
        "--chunk",
        type=number(1, 1e9, integer=True),
        metavar="N",
        help="points per task (default: about 10⁶ ticks of simulation per task, ≥ 4 tasks per worker)",
    )
    p.add_argument(
        "--settle-after",
        type=number(0.0, 1e6),
        default=5.0,
        metavar="S",
        help="the settled_* errors are taken from S seconds after the operator's input ends (default 5)",
    )
    p.add_argument(
        "--settle-band",
        type=number(0.0, 1.0, lo_open=True, hi_open=True),
        default=0.05,
        metavar="F",
        help="settling time: until the error stays within F × its peak (default 0.05)",
    )
    p.add_argument("--live-rules", action="store_true", help="receivers follow the live sites' rules (as teleop sim)")
    p.add_argument("--no-plot", action="store_true", help="write the table only")
    p.add_argument("--plot", metavar="DIR", help="only re-draw the figures of the sweep in DIR from its table")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")


class Progress:
    """Points done, rate and time left on stderr: one line rewritten on a terminal, else a line
    every few seconds."""

    def __init__(self, total: int, kept: int, stream: TextIO, quiet: bool) -> None:
        self.total, self.kept, self.done = total, kept, 0
        self.stream, self.quiet = stream, quiet
        self.t0 = time.monotonic()
        self.last = 0.0
        self.tty = stream.isatty()

    def add(self, n: int) -> None:
        self.done += n
        now = time.monotonic()
        final = self.kept + self.done >= self.total
        if self.quiet or (not final and now - self.last < (0.2 if self.tty else 5.0)):
            return
        self.last = now
        elapsed = max(now - self.t0, 1e-9)
        rate = self.done / elapsed
        left = (self.total - self.kept - self.done) / rate if rate > 0 else float("inf")
        line = (
            f"sweep: {self.kept + self.done}/{self.total} points ({100 * (self.kept + self.done) / self.total:.0f} %), "
            f"{rate:.3g} points/s, {_duration(left)} left"
        )
        self.stream.write(f"\r{line}\033[K" if self.tty else line + "\n")
        if self.tty and final:
            self.stream.write("\n")
        self.stream.flush()


def _duration(s: float) -> str:
    if not s < 1e9:
        return "?"
    if s < 60:
        return f"{s:.0f} s"
    if s < 3600:
        return f"{s // 60:.0f} min {s % 60:02.0f} s"
    return f"{s // 3600:.0f} h {s % 3600 // 60:02.0f} min"


def run(args: argparse.Namespace) -> int:
    from teleop.shared.core.errors import UserError

    if args.plot is not None:
        if args.scenario or args.grid or args.points:
            raise UserError("--plot DIR: only re-draws a finished sweep; give no SCENARIO, --grid or --points")
        return _plot(Path(args.plot))
    if not args.scenario:
        raise UserError("SCENARIO: missing (e.g. teleop sweep paper_loss2 --grid " + EXAMPLE + " --out runs/sweep)")
    if not args.out:
        raise UserError("--out DIR: required (where the table, the figures and the finished chunks go)")
    if not args.grid and not args.points:
        raise UserError(f"nothing to sweep: give --grid KEY=VALUES (e.g. --grid {EXAMPLE}) or --points FILE.csv")
    if args.points and (args.grid or args.samples):
        raise UserError("--points: not with --grid or --samples (the file lists every point)")
    if args.dask and args.jobs:
        raise UserError("--jobs: not with --dask (the cluster's workers run the points)")
    return _sweep(args)


def _sweep(args: argparse.Namespace) -> int:
    from teleop.analysis import sweep as sw
    from teleop.cli.sim import check_memory
    from teleop.scenarios import path as scenario_path
    from teleop.shared.core.config import load_raw
    from teleop.shared.core.errors import UserError

    src = scenario_path(args.scenario)
    spec = sw.SweepSpec(
        scenario=args.scenario,
        raw=load_raw(src),
        base_dir=str(Path(src).resolve().parent),
        settle_after_s=args.settle_after,
        settle_band=args.settle_band,
        live_rules=args.live_rules,
    )
    base_sets = tuple(args.set)
    spec.load(base_sets)  # a bad --set is named as such, before the grid's points
    if args.points:
        axes, points = sw.read_points_file(args.points, base_sets)
        mode = "points"
    else:
        axes = [sw.parse_axis(g, sampling=args.samples is not None) for g in args.grid]
        mode = "samples" if args.samples is not None else "grid"
    sw.check_axes(axes, base_sets)
    count = len(points) if mode == "points" else (args.samples if mode == "samples" else sw.grid_count(axes))
    if count > sw.HARD_MAX_POINTS:
        raise UserError(f"{count:,} points: more than {sw.HARD_MAX_POINTS:,}, even with --yes; sweep coarser or sample")
    if count > sw.MAX_POINTS_WITHOUT_YES and not args.yes:
        raise UserError(
            f"{count:,} points: more than {sw.MAX_POINTS_WITHOUT_YES:,}; add --yes to run them all "
            "(or sample the space with --samples N)"
        )
    if mode == "grid":
        points = sw.grid_points(axes, base_sets)
    elif mode == "samples":
        points = sw.lhs_points(axes, args.samples, args.seed, base_sets)
    cost = sw.validate_points(spec, points)
    check_memory(spec.load(points[max(range(len(points)), key=cost.__getitem__)].overrides), False)

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a directory")
    done = sw.finished_rows(out, spec, args.resume)
    todo = [p for p in points if p.key not in done]
    kept = len(points) - len(todo)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"--out {out}: cannot create: {e.strerror or e}") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise UserError(f"--out {out}: cannot write: permission denied")
    jobs = 1 if args.dask else (args.jobs or len(os.sched_getaffinity(0)))
    workers = jobs if not args.dask else 4  # (the cluster's size is not known before connecting)
    chunks = sw.chunk_points(todo, [cost[p.index] for p in todo], workers, size=args.chunk)
    runner = f"dask {args.dask}" if args.dask else f"local, {jobs} process{'es' if jobs > 1 else ''}"
    meta: dict[str, Any] = {
        "scenario": args.scenario,
        "scenario_file": str(src),
        "set": list(base_sets),
        "mode": mode,
        "axes": [a.describe() for a in axes],
        "samples": args.samples,
        "seed": args.seed if mode == "samples" else None,
        "points": len(points),
        "settle_after_s": spec.settle_after_s,
        "settle_band": spec.settle_band,
        "live_rules": spec.live_rules,
        "fingerprint": spec.fingerprint(),
        "runner": runner,
        "chunks": len(chunks),
        "finished": False,
    }
    sw.write_meta(out, meta)
    if kept and not args.quiet:
        print(f"sweep: {kept} of {len(points)} points already in {out}, {len(todo)} to run", file=sys.stderr)

    progress = Progress(len(points), kept, sys.stderr, args.quiet)
    new_rows = 0

    def save(rows: list[dict[str, Any]]) -> None:
        nonlocal new_rows
        sw.write_part(out, rows)
        new_rows += len(rows)
        progress.add(len(rows))

    stop = sw.StopRequest()

    def on_signal(_sig: int, _frame: FrameType | None) -> None:
        stop.count += 1

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    t0 = time.perf_counter()
    try:
        if args.dask:
            complete = sw.run_dask(spec, chunks, args.dask, save, stop)
        else:
            complete = sw.run_local(spec, chunks, jobs, save, stop)
    finally:
        if stop.count < 2:
            for s, h in old.items():
                signal.signal(s, h)
    wall = time.perf_counter() - t0
    if not complete or stop():
        print(
            f"\nteleop sweep: interrupted: {kept + new_rows} of {len(points)} points kept in {out} "
            f"(the same command with --resume runs the other {len(points) - kept - new_rows})",
            file=sys.stderr,
        )
        if stop.count >= 2:  # asked twice: do not wait for the running chunks (the workers die with us)
            sys.stderr.flush()
            sys.stdout.flush()
            os._exit(130)
        return 130

    by_key = {"\n".join(r["overrides"]): r for r in sw.read_parts(out)}
    missing = [p for p in points if p.key not in by_key]
    if missing:
        raise UserError(f"--out {out}: {len(missing)} finished points are missing from {out / sw.PARTS}")
    rows = [by_key[p.key] | {"point": p.index} for p in points]
    table, csv = sw.write_results(out, rows)
    meta |= {
        "finished": True,
        "wall_s": wall,
        "points_run": len(todo),
        "points_per_s": len(todo) / wall if wall > 0 and todo else None,
    }
    sw.write_meta(out, meta)
    print(f"sweep           {args.scenario}: {len(points)} points ({mode}; {', '.join(a.key for a in axes)})")
    print(
        f"ran             {len(todo)} points in {wall:.1f} s ({runner})"
        + (f", {kept} kept from before" if kept else "")
    )
    passive = sum(1 for r in rows if r["passive"])
    diverged = sum(1 for r in rows if r["diverged"])
    print(f"passive         {passive} of {len(rows)} points" + (f"; {diverged} diverged" if diverged else ""))
    print(f"table           {table}  {csv}")
    if not args.no_plot:
        from teleop.analysis.sweep_plot import draw

        for f in draw(out):
            print(f"figure          {f}")
    return 0


def _plot(out: Path) -> int:
    from teleop.analysis.sweep_plot import draw

    for f in draw(out):
        print(f"figure          {f}")
    return 0
