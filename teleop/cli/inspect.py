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
import contextlib
import json
import math
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from teleop.shared.core.summary import Summary
    from teleop.shared.log.logdata import LogData, RigLog, Stream

__all__ = ["inspect_log", "rig_summary", "seq_report", "timing_report"]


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
        print(json.dumps(_finite(report)))
    else:
        print("\n".join(format_report(report)))
    return 0


# ---------------------------------------------------------------- analysis (pure, on loaded arrays)


def rig_summary(rig: RigLog) -> Summary:
    """The run summary of one rig from its states (tracking error) and channel/stats (E_ch,
    generated, packet counts); parts whose topics are absent are NaN / 0."""
    from teleop.shared.core.summary import summarize
    from teleop.shared.log.logdata import aligned_positions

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


TICK_TOPICS = {"master/state": "master", "master/wave": "master", "slave/state": "slave", "slave/wave": "slave"}


def _mode(v: np.ndarray[Any, Any]) -> float | None:
    """The most common finite positive value (a forged epoch or two do not move it), or None."""
    v = v[np.isfinite(v) & (v > 0)]
    if not v.size:
        return None
    vals, counts = np.unique(v, return_counts=True)
    return float(vals[int(np.argmax(counts))])


def completeness(log: LogData, r: RigLog) -> dict[str, dict[str, Any]]:
    """Per tick topic (one message per tick of its site, ``TICK_TOPICS``): the ticks due and how many
    of them the log holds. Due: from tick 0 (the recorder started before the rig's epoch, or a
    simulator's log) or the first tick in the log, to the tick the site stopped at (its ``stopped``
    event), else the recorder's stop (its ``recorder`` metadata: an upper bound, ``bound``), else
    the last tick in the log. {} without a rate (epoch messages or the log's metadata)."""
    meta, rec = log.metadata.get("teleop", {}), log.metadata.get("recorder", {})
    ep = r.get("epoch")
    rate = _mode(ep.num("rate_hz")) if ep is not None and ep.has("rate_hz") else None
    epoch_ns = _mode(ep.num("epoch_ns")) if ep is not None and ep.has("epoch_ns") else None
    rate = rate or _float(meta.get("rate_hz"))
    epoch_ns = epoch_ns or _float(rec.get("epoch_ns"))
    if not rate:
        return {}
    started = _float(meta.get("started_ns"))
    from_zero = meta.get("source") == "teleop sim" or (
        started is not None and epoch_ns is not None and started <= epoch_ns
    )
    stops: dict[str, float] = {}
    evs = r.get("events")
    if evs is not None and evs.has("event") and evs.has("source"):
        t = evs.num("t")
        for i in np.flatnonzero(evs["event"] == "stopped"):
            src = evs["source"][i]
            if src in ("master", "slave") and math.isfinite(t[i]):
                stops[src] = max(stops.get(src, 0.0), float(t[i]))
    out: dict[str, dict[str, Any]] = {}
    for name, site in TICK_TOPICS.items():
        s = r.get(name)
        if s is None or not s.has("seq") or s["seq"].dtype.kind not in "iu":
            continue
        seq = np.unique(s["seq"].astype(np.int64))
        start = 0 if from_zero else int(seq[0])
        bound = False
        if site in stops:
            end = round(stops[site] * rate)
        elif epoch_ns is not None and _float(rec.get("stopped_ns")) is not None:
            end = max(int(seq[-1]) + 1, math.floor((float(rec["stopped_ns"]) - epoch_ns) * 1e-9 * rate))
            bound = True
        else:
            end = int(seq[-1]) + 1
        held = int(((seq >= start) & (seq < end)).sum())
        out[name] = {"messages": held, "due": max(end - start, held), "bound": bound}
    return out


def _float(v: Any) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def recorder_account(log: LogData) -> dict[str, Any] | None:
    """The live recorder's account at its stop (the log's ``recorder`` metadata), or None."""
    rec = log.metadata.get("recorder")
    if rec is None:
        return None
    try:
        by_topic = json.loads(rec.get("lost_by_topic", "{}"))
    except ValueError:
        by_topic = {}
    return {
        "received": int(_float(rec.get("received")) or 0),
        "written": int(_float(rec.get("written")) or 0),
        "lost": int(_float(rec.get("lost")) or 0),
        "lost_by_topic": by_topic if isinstance(by_topic, dict) else {},
    }


def inspect_log(log: LogData, rig: str | None = None) -> dict[str, Any]:
    """Everything ``teleop inspect`` reports, as a JSON-ready dict."""
    from teleop.shared.log.logdata import STATE_TOPICS, WAVE_TOPICS

    rigs = log.select_rigs(rig)
    span = log.span_ns
    topics = {
        topic: {"messages": len(s), "rate_hz": _rate_hz(s), "bad": s.bad, "invalid": s.invalid}
        for topic, s in sorted(log.streams.items())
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
            "completeness": completeness(log, r),
        }
    return {
        "path": str(log.path),
        "size_bytes": log.size_bytes,
        "metadata": log.metadata,
        "messages": sum(len(s) for s in log.streams.values()),
        "duration_s": (span[1] - span[0]) * 1e-9 if span else 0.0,
        "topics": topics,
        "recorder": recorder_account(log),
        "provenance": provenance_report(log),
        "rigs": out_rigs,
    }


def provenance_report(log: LogData) -> dict[str, Any] | None:
    """How the log was made: its ``provenance`` metadata (overrides decoded) and its attachments
    (name → media type and size), or None for a log that carries neither."""
    from teleop.shared.log.mcaplog import PROVENANCE

    fields: dict[str, Any] = dict(log.metadata.get(PROVENANCE, {}))
    if not fields and not log.attachments:
        return None
    if "overrides" in fields:
        with contextlib.suppress(ValueError):
            fields["overrides"] = json.loads(fields["overrides"])
    fields["attachments"] = {n: {"media_type": m, "bytes": b} for n, (m, b) in log.attachments.items()}
    return fields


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
