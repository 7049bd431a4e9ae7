"""``teleop replay LOG [--set KEY=VALUE ...] [--out DIR]``: re-run a recorded run in the simulator
with the operator force it applied, under the same or a changed channel; recorded and replayed side
by side (table, and with ``--out`` a figure, the numbers as JSON and the replayed run's log).
docs/replay.md says how close an unchanged replay of a live log is."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from teleop.shared.core.errors import UserError

if TYPE_CHECKING:
    from teleop.shared.core.config import Scenario
    from teleop.shared.log.logdata import LogData


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Re-run a recorded run (live or teleop sim) in the simulator, the master driven by the force the "
        "operator applied (from the log: scripted, dashboard pulses, the hand), under the same channel or one "
        "changed with --set; print recorded and replayed side by side. See docs/replay.md."
    )
    p.add_argument("log", metavar="LOG", help="an MCAP log of a live or simulated run")
    p.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="change a scenario field for the replay, e.g. --set channel.delay_s=0.05 (repeatable; not operator.*)",
    )
    p.add_argument("--out", metavar="DIR", help="write replay.png, replay.json and replay.mcap (the replayed run) here")
    p.add_argument(
        "--scenario",
        metavar="NAME|FILE",
        help="the scenario the log ran, for a log that does not carry it (default: the log's scenario.toml)",
    )
    p.add_argument("--rig", help="the rig of the log to replay (default: its only one)")
    p.add_argument(
        "--rules",
        choices=("live", "lockstep"),
        help="receiver rules of the replay (default: live for a live log, a sim log's own)",
    )
    from teleop.cli.rig_args import number

    p.add_argument("--dpi", type=number(10, 1200, integer=True), default=110, help="PNG resolution (default 110)")


def _fields(log: LogData) -> dict[str, str]:
    """How the log was made: its ``teleop`` metadata, then its provenance record over it."""
    return dict(log.metadata.get("teleop", {})) | dict(log.metadata.get("provenance", {}))


def _scenarios(args: argparse.Namespace, log: LogData) -> tuple[Scenario, Scenario, str]:
    """(the scenario the log ran, the one to replay it under, where the first came from)."""
    from teleop.scenarios import path as scenario_path
    from teleop.shared.core.config import load_scenario, loads_scenario
    from teleop.shared.log import provenance

    if args.scenario is not None:
        path = scenario_path(args.scenario)
        return load_scenario(path), load_scenario(path, list(args.set)), f"--scenario {args.scenario}"
    try:
        ls = provenance.log_scenario(args.log)
    except UserError as e:
        raise UserError(f"{e}; give the scenario it ran with --scenario NAME|FILE") from None
    base_dir = str(ls.path.resolve().parent)
    what = f"{ls.path}: scenario.toml"
    base = loads_scenario(ls.toml, [], base_dir=base_dir, what=what)
    changed = loads_scenario(ls.toml, list(args.set), base_dir=base_dir, what=what)
    name = ls.fields.get("scenario") or "?"
    return base, changed, f"the log's scenario.toml ({name})"


def _fmt(v: Any, fmt: str) -> str:
    if isinstance(v, str):
        return v
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return format(v, fmt)


def table(columns: list[tuple[str, dict[str, Any]]]) -> list[str]:
    """The metrics of each run, one row per metric, one column per run."""
    from teleop.analysis.replay import METRIC_ROWS

    width = max(16, *(len(h) + 2 for h, _ in columns))
    lines = [f"{'':32}" + "".join(f"{h:>{width}}" for h, _ in columns)]
    for key, (label, fmt) in METRIC_ROWS.items():
        lines.append(f"{label:32}" + "".join(f"{_fmt(col[key], fmt):>{width}}" for _, col in columns))
    return lines


def agreement_line(a: dict[str, dict[str, float]]) -> str:
    parts = [
        f"q_{site[0]} RMS difference {v['rms']:.3g} ({v['relative']:.3g} of its motion, max {v['max']:.3g}; "
        f"same packet at {v['same_packet']:.2%} of the ticks)"
        for site, v in a.items()
    ]
    return "replay as recorded vs the recording: " + "; ".join(parts)


def run(args: argparse.Namespace) -> int:
    from teleop.analysis import replay
    from teleop.analysis.plotting import save
    from teleop.shared.core.errors import check_not_input, check_writable
    from teleop.shared.log import provenance
    from teleop.shared.log.logdata import load_log
    from teleop.shared.log.simlog import write_log

    replay.check_sets(args.set)
    out = Path(args.out) if args.out else None
    files = {}
    if out is not None:
        files = {k: out / f"replay.{k}" for k in ("png", "json", "mcap")}
        for f in files.values():
            check_writable(f, "--out")
            check_not_input(f, "--out", [args.log])
    log = load_log(args.log)
    rec = replay.recording(log, args.rig)
    base, changed, source = _scenarios(args, log)
    replay.check_rate(base, log, rec)
    fields = _fields(log)
    from_sim = fields.get("source") == "teleop sim"
    rules = args.rules or (fields.get("receiver_rules", "lockstep") if from_sim else "live")
    live_rules = rules == "live"

    same = replay.simulate_replay(base, rec, live_rules)
    runs = [("replay", same)]
    if args.set:
        runs.append(("replay --set", replay.simulate_replay(changed, rec, live_rules)))
    dt = base.run.dt_s
    print(
        f"replay of {args.log} (rig {rec.rig}, {rec.n_ticks} ticks, {rec.n_ticks * dt:.3f} s, "
        f"{'simulated' if from_sim else 'live'}): scenario from {source}; receivers: {rules} rules"
    )
    if args.set:
        print("changed: " + " ".join(f"--set {s}" for s in args.set))
    for n in rec.notes:
        print(f"note: {n}")
    columns = [("recorded", replay.recorded_metrics(rec, dt))] + [(lb, replay.sim_metrics(r)) for lb, r in runs]
    print("\n".join(table(columns)))
    agree = replay.agreement(rec, same)
    print(agreement_line(agree))
    if out is not None:
        title = f"teleop replay {Path(args.log).name}" + (f"  --set {' '.join(args.set)}" if args.set else "")
        save(replay.fig_replay(rec, runs, title), files["png"], dpi=args.dpi)
        doc = {
            "log": str(args.log),
            "rig": rec.rig,
            "scenario": source,
            "set": list(args.set),
            "receiver_rules": rules,
            "ticks": rec.n_ticks,
            "notes": rec.notes,
            "metrics": dict(columns),
            "agreement": agree,
        }
        files["json"].write_text(json.dumps(_finite(doc), indent=2) + "\n")
        last = runs[-1][1]
        pv = provenance.build(
            last.scenario,
            "teleop replay",
            source,
            list(args.set),
            {"replay_of": str(args.log), "receiver_rules": rules},
        )
        write_log(last, files["mcap"], rig="replay", scenario_path=source, provenance=pv)
        print(f"wrote {files['png']}, {files['json']}, {files['mcap']}")
    return 0


def _finite(v: Any) -> Any:
    """``v`` for strict JSON: NaN and infinities as null, numpy numbers as Python ones."""
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_finite(x) for x in v]
    if isinstance(v, bool | str) or v is None:
        return v
    f = float(v)
    return f if math.isfinite(f) else None
