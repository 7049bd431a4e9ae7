"""``teleop inspect LOG.mcap [--json] [--rig RIG]``: what a log of the data contract holds.

Per topic: message count and rate (from MCAP log time). Per rig (``teleop/<rig>/...``, detected from
the topic names): the run summary that ``teleop sim`` prints, recomputed from the log alone
(:func:`shared.summary.summarize` over the states and channel/stats), the seq gaps of every wave
topic, and the sites' timing (``late_us`` and ``rx_age_us`` percentiles from the states).
"""

from __future__ import annotations

import argparse
import json
import math
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from shared.summary import Summary
    from teleop.logdata import LogData, RigLog, Stream

__all__ = ["inspect_log", "rig_summary", "seq_report", "timing_report"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", metavar="LOG.mcap", help="an MCAP log written by teleop sim or the live recorder")
    p.add_argument("--rig", help="only this rig (default: every rig found in the topic names)")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")


def run(args: argparse.Namespace) -> int:
    from teleop.logdata import load_log

    log = load_log(args.log)
    report = inspect_log(log, args.rig)
    if args.json:
        print(json.dumps(_finite(report)))
    else:
        print("\n".join(format_report(report)))
    return 0


# ---------------------------------------------------------------- analysis (pure, on loaded arrays)


def rig_summary(rig: RigLog) -> Summary:
    """The run summary of one rig from its states (tracking error) and channel/stats (E_ch,
    generated, packet counts); parts whose topics are absent are NaN / 0."""
    from shared.summary import summarize
    from teleop.logdata import aligned_positions

    pos = aligned_positions(rig)
    t, q_m, q_s = pos if pos is not None else (np.zeros(0), np.zeros((0, 1)), np.zeros((0, 1)))
    st = rig.get("channel/stats")
    energy = np.zeros(0)
    generated, delivered, dropped, lost = math.nan, 0, 0, 0
    if st is not None:
        if st.has("energy"):
            e = st.num("energy")
            energy = e[np.isfinite(e)]
        generated = _last(st, "generated", math.nan)
        delivered = int(_last(st, "delivered", 0))
        dropped = int(_last(st, "dropped", 0))
        lost = int(_last(st, "lost", -1))  # -1: a log from before ``lost`` existed
    return summarize(t, q_m, q_s, energy, generated, delivered, dropped, lost)


def _last(s: Stream, name: str, default: float) -> float:
    if not s.has(name):
        return default
    v = s.num(name)
    v = v[np.isfinite(v)]
    return float(v[-1]) if v.size else default


def seq_report(s: Stream) -> dict[str, int] | None:
    """Per-sender sequence numbers in arrival (log-time) order: gaps (jumps > 1), missing (seqs
    skipped), reordered (a seq lower than its predecessor), duplicates (the same seq twice in a row)."""
    if not s.has("seq") or s["seq"].dtype.kind not in "iu" or len(s) == 0:
        return None
    seq = s["seq"].astype(np.int64)
    d = np.diff(seq)
    jumps = d[d > 1]
    return {
        "messages": len(s),
        "first": int(seq[0]),
        "last": int(seq[-1]),
        "gaps": int(jumps.size),
        "missing": int((jumps - 1).sum()),
        "reordered": int((d < 0).sum()),
        "duplicates": int((d == 0).sum()),
    }


def _pct(v: np.ndarray[Any, Any], q: float) -> float:
    v = v[np.isfinite(v)]
    return float(np.percentile(v, q)) if v.size else math.nan


def timing_report(s: Stream) -> dict[str, float | int]:
    """How late each tick started (``late_us``) and how old the wave in use was (``rx_age_us``,
    ticks that used no packet excluded and counted in ``no_packet``)."""
    out: dict[str, float | int] = {}
    if s.has("late_us"):
        late = s.num("late_us")
        out |= {"late_us_p50": _pct(late, 50), "late_us_p99": _pct(late, 99)}
    if s.has("rx_age_us"):
        age = s.num("rx_age_us")
        used = age >= 0
        out |= {
            "rx_age_us_p50": _pct(age[used], 50),
            "rx_age_us_p99": _pct(age[used], 99),
            "no_packet": int((~used).sum()),
        }
    return out


def _rate_hz(s: Stream) -> float | None:
    if len(s) < 2:
        return None
    span = float(s.log_time_ns[-1] - s.log_time_ns[0]) * 1e-9
    return (len(s) - 1) / span if span > 0 else None


def inspect_log(log: LogData, rig: str | None = None) -> dict[str, Any]:
    """Everything ``teleop inspect`` reports, as a JSON-ready dict."""
    from teleop.logdata import STATE_TOPICS, WAVE_TOPICS

    rigs = log.select_rigs(rig)
    span = log.span_ns
    topics = {
        topic: {"messages": len(s), "rate_hz": _rate_hz(s), "bad": s.bad} for topic, s in sorted(log.streams.items())
    }
    out_rigs: dict[str, Any] = {}
    for r in rigs:
        seq = {name: rep for name in WAVE_TOPICS if (s := r.get(name)) is not None and (rep := seq_report(s))}
        timing = {name: timing_report(s) for name in STATE_TOPICS if (s := r.get(name)) is not None}
        out_rigs[r.name] = {
            "summary": rig_summary(r).as_dict(),
            "has_states": r.get("master/state") is not None and r.get("slave/state") is not None,
            "has_stats": r.get("channel/stats") is not None,
            "seq": seq,
            "timing": timing,
        }
    return {
        "path": str(log.path),
        "size_bytes": log.size_bytes,
        "metadata": log.metadata,
        "messages": sum(len(s) for s in log.streams.values()),
        "duration_s": (span[1] - span[0]) * 1e-9 if span else 0.0,
        "topics": topics,
        "rigs": out_rigs,
    }


def _finite(x: Any) -> Any:
    """NaN and infinities become null: strict JSON."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    return x


# ---------------------------------------------------------------- text


def _g(x: float | None, fmt: str = ".4g") -> str:
    return "n/a" if x is None or not math.isfinite(x) else format(x, fmt)


def format_report(rep: dict[str, Any]) -> list[str]:
    from shared.summary import Summary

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
