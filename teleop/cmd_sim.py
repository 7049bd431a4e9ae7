"""``teleop sim SCENARIO --log OUT.mcap``."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from shared.config import Scenario


def add_arguments(p: argparse.ArgumentParser) -> None:
    from teleop.rig_args import add_scenario_arguments

    add_scenario_arguments(p)
    p.add_argument("--log", metavar="OUT.mcap", help="write every topic of every tick to this MCAP file")
    p.add_argument("--duration", type=float, metavar="S", help="override run.duration_s")
    p.add_argument("--rig", default="sim", help="rig name used in the log's topics (default: sim)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument(
        "--live-rules",
        action="store_true",
        help="receivers follow the live sites' rules (live.grace_ticks, then on_missing; peer gone after "
        "live.watchdog_ms): predicts the rig where packets stay away for long (drop windows, hold)",
    )


def overrides(args: argparse.Namespace) -> list[str]:
    sets = list(args.set)
    if getattr(args, "duration", None) is not None:
        sets.append(f"run.duration_s={args.duration}")
    return sets


def run(args: argparse.Namespace) -> int:
    from shared.bus import check_rig
    from shared.config import load_scenario
    from shared.sim import simulate
    from shared.simlog import write_log
    from shared.summary import summarize_sim
    from teleop.errors import check_not_input, check_writable, write_replacing
    from teleop.scenarios import path as scenario_path

    src = scenario_path(args.scenario)
    s = load_scenario(src, overrides(args))
    check_rig(args.rig)
    check_memory(s, bool(args.log))
    if args.log:
        check_writable(args.log, "--log")  # before the run, not after it
        check_not_input(args.log, "--log", [src, *s.input_files])
    t0 = time.perf_counter()
    res = simulate(s, live_rules=args.live_rules)
    t_sim = time.perf_counter() - t0
    n_msgs = 0
    if args.log:
        n_msgs = write_replacing(
            args.log, "--log", lambda part: write_log(res, part, rig=args.rig, scenario_path=str(args.scenario))
        )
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


# Peak memory of ``teleop sim`` (measured: paper_loss2, 1 joint, 100 s vs 600 s): the arrays, ≈ 0.4 kB
# a tick; with --log, the packets' release order (32 B a tick) and one slice of the log encoded at a
# time (shared.simlog.SLICE_TICKS ticks, tens of MB, taken as 128 MiB). Scaled by the joint count.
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
    from teleop.errors import UserError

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
