"""``teleop inspect LOG.mcap [--json] [--rig RIG]``: what a log of the data contract holds.

Per topic: message count and rate (from MCAP log time). Per rig (``teleop/<rig>/...``, detected from
the topic names): the run summary that ``teleop sim`` prints, recomputed from the log alone
(:func:`teleop.shared.core.summary.summarize` over the states and channel/stats), the seq gaps of every wave
topic, the sites' timing (``late_us`` and ``rx_age_us`` percentiles from the states), and, for each
per-tick topic, whether it holds every tick due (``incomplete: N of M``). It also says how many
messages on a topic do not match the contract (left out of the analysis, :mod:`teleop.shared.log.logdata`)
and what the recorder lost (its account in the log's ``recorder`` metadata). Its provenance block
(``origin``) says how the log was made (the ``provenance`` metadata and attachments,
:mod:`teleop.shared.log.provenance`):
source, scenario and overrides, teleop version and commit, library versions, host, start time.
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

from teleop.analysis.inspect import finite_json, inspect_log


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", metavar="LOG.mcap", help="an MCAP log written by teleop sim or the live recorder")
    p.add_argument("--rig", help="only this rig (default: every rig found in the topic names)")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr (shown only on a terminal)")


def run(args: argparse.Namespace) -> int:
    from teleop.cli.progress import Progress
    from teleop.shared.log.logdata import load_log

    with Progress(args.quiet) as progress:
        bar = progress.task(f"reading {args.log} (chunks)", None)
        log = load_log(args.log, progress=lambda done, total: bar.update(done, total=total))
        bar.done()
    report = inspect_log(log, args.rig)
    if args.json:
        print(json.dumps(finite_json(report)))
    else:
        print("\n".join(format_report(report)))
    return 0


# ---------------------------------------------------------------- text
def _provenance_lines(prov: dict[str, Any] | None) -> list[str]:
    """The provenance block of the text report (headed ``origin``)."""
    if prov is None:
        return ["origin          not recorded (a log written before teleop recorded how a log was made)"]
    sets = prov.get("overrides")
    libs = ", ".join(f"{k} {prov[k]}" for k in ("zenoh", "mcap", "numpy", "python") if k in prov)
    version = prov.get("teleop_version", "?") + (
        f" (commit {prov['teleop_commit']})" if "teleop_commit" in prov else ""
    )
    rows = [
        ("made by", prov.get("source")),
        ("scenario", prov.get("scenario")),
        ("overrides", " ".join(f"--set {x}" for x in sets) if isinstance(sets, list) and sets else "none"),
        ("from log", prov.get("from_log")),
        ("teleop", version if "teleop_version" in prov else None),
        ("libraries", libs or None),
        ("host", prov.get("host")),
        ("started", prov.get("started")),
        ("attached", ", ".join(f"{n} ({a['bytes']} B)" for n, a in prov["attachments"].items()) or "nothing"),
    ]
    return ["origin"] + [f"  {k:<14}{v}" for k, v in rows if v]  # (not "provenance": it holds "nan")


def _g(x: float | None, fmt: str = ".4g") -> str:
    return "n/a" if x is None or not math.isfinite(x) else format(x, fmt)


def format_report(rep: dict[str, Any]) -> list[str]:
    from teleop.shared.core.summary import Summary

    meta = rep["metadata"].get("teleop", {})
    origin = ", ".join(f"{k} {v}" for k, v in (("source", meta.get("source")), ("scenario", meta.get("scenario"))) if v)
    lines = [
        f"log             {rep['path']}  ({rep['size_bytes'] / 1e6:.1f} MB, {rep['messages']} messages"
        + (f", {origin})" if origin else ")"),
        f"duration        {rep['duration_s']:.3f} s of log time",
        "",
        f"{'topic':<40} {'messages':>9} {'rate_hz':>9}",
    ]
    for topic, t in rep["topics"].items():
        bad = f"  ({t['bad']} not JSON objects)" if t["bad"] else ""
        lines.append(f"{topic:<40} {t['messages']:>9} {_g(t['rate_hz'], '.1f'):>9}{bad}")
    for topic, t in rep["topics"].items():
        if t.get("invalid"):
            lines.append(f"{t['invalid']} messages on {topic} do not match the contract, ignored")
    lines += ["", *_provenance_lines(rep.get("provenance"))]
    acc = rep.get("recorder")
    if acc is not None and acc["lost"]:
        detail = ", ".join(f"{k}: {v}" for k, v in acc["lost_by_topic"].items())
        lines.append(f"recorder        LOST {acc['lost']} messages put on the bus ({detail}); wrote {acc['written']}")
    if not rep["rigs"]:
        lines += ["", "no rig: no topic of the data contract (teleop/<rig>/...) in this log"]
    for name, r in rep["rigs"].items():
        lines += ["", f"rig {name}"]
        s = Summary(**r["summary"])
        if r["has_states"] and r["has_stats"]:
            lines += [f"  {x}" for x in s.lines()]
        else:
            if r["has_states"]:
                lines += [f"  {x}" for x in s.lines()[:2]]
            else:
                lines.append("  tracking error  n/a (needs master/state and slave/state)")
            if r["has_stats"]:
                lines += [f"  {x}" for x in s.lines()[2:]]
            else:
                lines.append("  channel         n/a (no channel/stats)")
        if r["seq"]:
            lines.append(
                f"  {'seq':<18} {'first':>8} {'last':>8} {'gaps':>6} {'missing':>8} {'reordered':>9} {'dup':>5}"
            )
            for topic, q in r["seq"].items():
                lines.append(
                    f"  {topic:<18} {q['first']:>8} {q['last']:>8} {q['gaps']:>6} {q['missing']:>8} "
                    f"{q['reordered']:>9} {q['duplicates']:>5}"
                )
        for topic, c in r.get("completeness", {}).items():
            if c["messages"] < c["due"]:
                upto = "up to " if c["bound"] else ""
                lines.append(f"  {topic:<18} incomplete: {c['messages']} of {upto}{c['due']} ticks due")
        for topic, tm in r["timing"].items():
            parts = []
            if "late_us_p50" in tm:
                parts.append(f"late_us p50 {_g(tm['late_us_p50'], '.0f')} p99 {_g(tm['late_us_p99'], '.0f')}")
            if "rx_age_us_p50" in tm:
                parts.append(
                    f"rx_age_us p50 {_g(tm['rx_age_us_p50'], '.0f')} p99 {_g(tm['rx_age_us_p99'], '.0f')}"
                    f"  no packet {tm['no_packet']} ticks"
                )
            if parts:
                lines.append(f"  {topic:<18} " + "   ".join(parts))
    return lines
