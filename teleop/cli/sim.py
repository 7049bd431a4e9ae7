"""``teleop sim SCENARIO --log OUT.mcap`` (or ``teleop sim --from-log LOG``: the scenario a log
records, re-run)."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from collections.abc import Callable

    from teleop.cli.progress import Task
    from teleop.shared.core.config import Scenario
    from teleop.shared.core.sim import Interrupted
    from teleop.shared.log.mcaplog import Provenance


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?", help="scenario TOML file, or the name of a shipped one (e.g. paper_loss2)")
    p.add_argument(
        "--from-log",
        metavar="LOG",
        help="instead of SCENARIO: the resolved scenario a log carries (its scenario.toml, a sim or a live "
        "log), re-run exactly (a sim log: also its receiver rules and rig name); --set still applies on top",
    )
    p.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="override a scenario field, e.g. --set channel.loss.rate=0.05 (repeatable)",
    )
    p.add_argument("--log", metavar="OUT.mcap", help="write every topic of every tick to this MCAP file")
    p.add_argument("--duration", type=float, metavar="S", help="override run.duration_s")
    p.add_argument("--rig", help="rig name used in the log's topics (default: sim, or the --from-log log's)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr (shown only on a terminal)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument(
        "--live-rules",
        action="store_true",
        help="receivers follow the live sites' rules (live.grace_ticks, then on_missing; peer gone after "
        "live.watchdog_ms): predicts the rig where packets stay away for long (drop windows, hold)",
    )
    p.add_argument(
        "--start-time",
        metavar="ISO8601",
        help="wall-clock time of rig t = 0 in the log, e.g. 2026-12-18T09:00:00Z (no zone: UTC; default: "
        "when the run starts); every log time is it + t (docs/foxglove.md)",
    )


def start_time_ns(text: str | None) -> int:
    """ns since the Unix epoch of ``--start-time`` (ISO 8601; UTC without a zone), or now if None."""
    from datetime import UTC, datetime

    from teleop.shared.core.errors import UserError

    if text is None:
        return time.time_ns()
    try:
        when = datetime.fromisoformat(text)
    except ValueError:
        raise UserError(f"--start-time {text!r}: not an ISO 8601 date and time (e.g. 2026-12-18T09:00:00Z)") from None
    if when.tzinfo is None:
        when = when.replace(tzinfo=UTC)
    ns = round(when.timestamp() * 1e6) * 1000
    if not 0 <= ns < 1 << 63:
        raise UserError(f"--start-time {text!r}: before 1970 or too far ahead")
    return ns


def overrides(args: argparse.Namespace) -> list[str]:
    sets = list(args.set)
    if getattr(args, "duration", None) is not None:
        sets.append(f"run.duration_s={args.duration}")
    return sets


class StopRequest:
    """SIGINT or SIGTERM during ``teleop sim``: the signal is noted and nothing is raised; the run
    polls this between slices of the simulation and of the log (:func:`teleop.shared.core.sim.simulate`'s and
    :func:`teleop.shared.log.simlog.write_log`'s ``stop``) and ends there. No KeyboardInterrupt: numba runs
    Python code (it unpickles the array types) when a compiled function hands arrays back, and does
    not check it for an error, so an exception that a signal handler raised there crashed the process
    (SIGSEGV). A second signal changes nothing (the stop comes within one slice); a signal that was
    ignored when the process started (``nohup``, a background job) stays ignored."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.signum = 0
        self._old: dict[int, Any] = {}
        for sig in self.SIGNALS:
            if signal.getsignal(sig) is not signal.SIG_IGN:
                self._old[sig] = signal.signal(sig, self._handler)

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        if not self.signum:
            self.signum = signum

    def __call__(self) -> bool:
        return self.signum != 0

    def restore(self) -> None:
        """Put back the handlers there were before."""
        for sig, old in self._old.items():
            signal.signal(sig, old if old is not None else signal.SIG_DFL)


def run(args: argparse.Namespace) -> int:
    stop = StopRequest()  # first: a Ctrl-C while the modules below load is seen by the first poll
    try:
        return _run(args, stop)
    finally:
        stop.restore()


def _run(args: argparse.Namespace, stop: StopRequest) -> int:
    from teleop.cli.progress import Progress
    from teleop.shared.core.errors import UserError, check_not_input, check_writable, write_replacing
    from teleop.shared.core.sim import Interrupted, simulate
    from teleop.shared.core.summary import summarize_sim
    from teleop.shared.log.mcaplog import log_writer_of
    from teleop.shared.log.simlog import write_log
    from teleop.shared.runtime.session import check_rig

    s, src, prov = _scenario(args)
    start_ns = start_time_ns(args.start_time) if args.start_time or args.log_start_ns is None else args.log_start_ns
    check_rig(args.rig)
    check_memory(s, bool(args.log))
    log_existed = False
    if args.log:
        check_writable(args.log, "--log")  # before the run, not after it
        check_not_input(args.log, "--log", [src, *s.input_files])
        writer = log_writer_of(args.log)  # a live recording there would be replaced under its writer
        if writer is not None:
            raise UserError(f"--log {args.log}: is being written by {writer}; choose another file")
        log_existed = Path(args.log).exists()
    t0 = time.perf_counter()
    n_msgs = 0
    try:
        with Progress(args.quiet) as progress:
            bar = progress.task(_first_run_label(), s.run.n_ticks)
            res = simulate(s, live_rules=args.live_rules, stop=stop, progress=lambda k: _advanced(bar, k))
            bar.done()
            t_sim = time.perf_counter() - t0
            if args.log:
                pv = prov(res.live_rules, start_ns)
                bar = progress.task(f"writing {args.log}", s.run.n_ticks)
                # Into a hidden file beside it, renamed at the end: an interrupted log is never created.
                n_msgs = write_replacing(
                    args.log,
                    "--log",
                    lambda part: write_log(
                        res,
                        part,
                        rig=args.rig,
                        scenario_path=args.scenario,
                        stop=stop,
                        provenance=pv,
                        progress=bar.update,
                        start_ns=start_ns,
                    ),
                )
                bar.done()
    except Interrupted as e:
        print(f"teleop sim: {_interrupted(e, stop.signum, args.log, log_existed)}", file=sys.stderr)
        return 128 + stop.signum
    if stop():  # after the last poll: the run and its log are whole, but a stop was asked for
        done = f"; the log {args.log} is complete" if args.log else ""
        print(f"teleop sim: interrupted ({signal.Signals(stop.signum).name}) after the run{done}", file=sys.stderr)
        return 128 + stop.signum
    wall = time.perf_counter() - t0
    summ = summarize_sim(res)
    if args.json:
        d = summ.as_dict() | {
            "wall_s": wall,
            "sim_s": t_sim,
            "steps_per_s": len(res.t) / t_sim,
            "messages": n_msgs,
            "energy_ports_min": float(res.energy_ports.min()),
            "receiver_rules": "live" if res.live_rules else "lockstep",
        }
        print(json.dumps(d))
        return _diverged(summ)
    print(f"scenario        {args.scenario}" + (f"  ({s.title})" if s.title else ""))
    if res.live_rules:
        print(f"receivers       live rules (grace {s.live.grace_ticks} ticks, watchdog {s.live.watchdog_ms:g} ms)")
    for line in summ.lines():
        print(line)
    print(f"port energy     min {res.energy_ports.min():.4g} (robots' view, incl. on_missing={s.channel.on_missing})")
    print(f"wall time       {wall:.2f} s  (simulation {t_sim:.2f} s, {len(res.t) / t_sim:,.0f} steps/s)")
    if args.log:
        print(f"log             {args.log}  ({n_msgs} messages)")
    return _diverged(summ)


def _scenario(args: argparse.Namespace) -> tuple[Scenario, Path, Callable[[bool, int], Provenance]]:
    """The scenario to run (from SCENARIO or ``--from-log``, with ``--set``), the file it came from,
    and its provenance for the log (given the receiver rules and the log's start time). Sets
    ``args.scenario`` (the name the log records), ``args.rig`` and ``args.log_start_ns`` (None, or
    a sim log's start time, so that its re-run has the same log times) and, from a sim log,
    ``args.live_rules``."""
    from teleop.scenarios import path as scenario_path
    from teleop.shared.core.config import load_scenario, loads_scenario
    from teleop.shared.core.errors import UserError
    from teleop.shared.log import provenance

    sets = overrides(args)
    args.log_start_ns = None
    if args.from_log is not None:
        if args.scenario is not None:
            raise UserError(f"give SCENARIO or --from-log, not both ({args.scenario}, --from-log {args.from_log})")
        ls = provenance.log_scenario(args.from_log)
        s = loads_scenario(ls.toml, sets, base_dir=str(ls.path.resolve().parent), what=f"{ls.path}: scenario.toml")
        from_sim = ls.fields.get("source") == "teleop sim"
        if args.rig is None and from_sim and ls.fields.get("rig"):
            args.rig = ls.fields["rig"]
        if from_sim and ls.fields.get("receiver_rules") == "live":
            args.live_rules = True
        if from_sim and ls.fields.get("log_start_ns", "").isdigit():
            args.log_start_ns = int(ls.fields["log_start_ns"])
        args.scenario = ls.fields.get("scenario") or str(ls.path)
        src, name, extra = ls.path, args.scenario, {"from_log": str(ls.path)}
        recorded = ls.overrides + sets  # (assignments: re-applied to the resolved TOML they change nothing)
    elif args.scenario is None:
        raise UserError("give a SCENARIO (a file or a shipped name, see teleop scenarios) or --from-log LOG")
    else:
        src = scenario_path(args.scenario)
        s = load_scenario(src, sets)
        name, extra, recorded = args.scenario, {}, sets
    if args.rig is None:
        args.rig = "sim"

    def prov(live_rules: bool, start_ns: int) -> Provenance:
        rules = {"rig": args.rig, "receiver_rules": "live" if live_rules else "lockstep", "log_start_ns": str(start_ns)}
        return provenance.build(s, "teleop sim", name, recorded, rules | extra)

    return s, src, prov


def _first_run_label() -> str:
    """The simulation bar's label: numba compiles the loop on the first run (a cache under
    ``__pycache__`` after that), which takes a while with the bar at 0."""
    return "simulating (compiling on the first run)"


def _advanced(bar: Task, ticks: int) -> None:
    bar.update(ticks, description="simulating" if ticks else None)


def _interrupted(e: Interrupted, signum: int, log: str | None, log_existed: bool) -> str:
    """The one line of an interrupted run: where it was, and what became of the log."""
    where = "while writing the log, at" if e.what == "log" else "at"
    head = f"interrupted ({signal.Signals(signum).name}) {where} t = {e.t_s:.3f} s of {e.duration_s:g} s"
    if not log:
        return f"{head} (no --log)"
    return f"{head}; no log written, {log} {'left as it was' if log_existed else 'not created'}"


# Peak memory of ``teleop sim`` (measured: paper_loss2, 1 joint, 100 s vs 600 s): the arrays, ≈ 0.4 kB
# a tick; with --log, the packets' release order (32 B a tick) and one slice of the log encoded at a
# time (teleop.shared.log.simlog.SLICE_TICKS ticks, tens of MB, taken as 128 MiB). Scaled by the joint count.
SIM_BYTES_PER_TICK = 400
LOG_BYTES_PER_TICK = 32
LOG_SLICE_BYTES = 128 << 20


UNLIMITED = 1 << 60  # cgroup "no limit" reads as max or as 2^63 rounded to a page


def _cgroup_free_bytes(root: Path = Path("/sys/fs/cgroup"), own: Path = Path("/proc/self/cgroup")) -> int | None:
    """Room left under this process's cgroup memory limits (v2 ``memory.max − memory.current``, v1
    ``memory.limit_in_bytes − memory.usage_in_bytes``, the inactive page cache of ``memory.stat`` not
    counted as used), the tightest of its cgroup and the parents above it; None without a limit. A
    container's limit is one that /proc/meminfo does not show."""
    try:
        lines = own.read_text().splitlines()
    except OSError:
        return None
    # (hierarchy's mount, own cgroup in it, limit file, usage file, memory.stat's reclaimable page cache)
    levels: list[tuple[Path, Path, str, str, str]] = []
    for line in lines:
        hier, _, rest = line.partition(":")
        controllers, _, path = rest.partition(":")
        rel = path.strip().lstrip("/")
        if hier == "0" and controllers == "":  # v2 unified hierarchy
            levels.append((root, root / rel, "memory.max", "memory.current", "inactive_file"))
        elif "memory" in controllers.split(","):  # v1 memory controller
            levels.append(
                (root / "memory", root / "memory" / rel, "memory.limit_in_bytes", "memory.usage_in_bytes",
                 "total_inactive_file")
            )  # fmt: skip
    free: int | None = None
    for top, own_dir, limit_name, usage_name, cache_name in levels:
        for d in (own_dir, *(p for p in own_dir.parents if p == top or top in p.parents)):
            try:
                limit_text = (d / limit_name).read_text().strip()
                limit = UNLIMITED if limit_text == "max" else int(limit_text)
                if limit < UNLIMITED:
                    used = int((d / usage_name).read_text().strip()) - _stat_value(d / "memory.stat", cache_name)
                    room = max(limit - used, 0)
                    free = room if free is None else min(free, room)
            except (OSError, ValueError):
                pass  # no such file at this level (the root cgroup has none) or not this view of it
    return free


def _stat_value(path: Path, key: str) -> int:
    """A value of a cgroup's memory.stat (0 if absent): the inactive page cache is in the usage but
    is given back under pressure, so it does not count against the room."""
    try:
        for line in path.read_text().splitlines():
            name, _, value = line.partition(" ")
            if name == key:
                return int(value)
    except (OSError, ValueError):
        pass
    return 0


def _available_bytes() -> int | None:
    """Memory a new allocation can use: the kernel's MemAvailable, or less under a cgroup limit."""
    avail: int | None = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                avail = int(line.split()[1]) * 1024
                break
    except (OSError, ValueError, IndexError):
        pass
    room = _cgroup_free_bytes()
    if room is not None:
        avail = room if avail is None else min(avail, room)
    return avail


def check_memory(s: Scenario, log: bool) -> None:
    """Refuse, before allocating, a run whose arrays (and log) would not fit in memory."""
    from teleop.shared.core.errors import UserError

    ticks = round(s.run.duration_s * s.run.rate_hz)
    need = ticks * SIM_BYTES_PER_TICK * (1 + s.n_joints) // 2
    if log:
        need += ticks * LOG_BYTES_PER_TICK + LOG_SLICE_BYTES * (1 + s.n_joints) // 2
    avail = _available_bytes()
    if avail is not None and need > 0.8 * avail:
        raise UserError(
            f"run.duration_s × run.rate_hz = {ticks:,} ticks needs ≈ {need / 2**30:.1f} GiB"
            f"{' with --log' if log else ''}; {avail / 2**30:.1f} GiB is available (shorten run.duration_s)"
        )


def _diverged(summ: Any) -> int:
    """1 (and why, on stderr) if the run blew up numerically: its numbers are not a result."""
    if summ.diverged_t < 0:
        return 0
    print(
        f"teleop sim: error: the simulation diverged at t = {summ.diverged_t:.4g} s (a numerically unstable "
        "setting, e.g. control.b·dt/M above ~2, or a stiff environment at this run.rate_hz)",
        file=sys.stderr,
    )
    return 1
