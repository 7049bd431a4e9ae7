"""What a log of the data contract holds, computed from the loaded arrays alone (``teleop inspect``).

Per rig: the run summary that ``teleop sim`` prints (:func:`teleop.shared.core.summary.summarize` over the
states and channel/stats), the seq gaps of every wave topic, the sites' timing (``late_us`` and
``rx_age_us`` percentiles), whether each per-tick topic holds every tick due, the recorder's account
and the provenance record.
"""

from __future__ import annotations

import contextlib
import json
import math
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from teleop.shared.core.summary import Summary
    from teleop.shared.log.logdata import LogData, RigLog, Stream

__all__ = ["finite_json", "inspect_log", "rig_summary", "seq_report", "timing_report"]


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


def finite_json(x: Any) -> Any:
    """NaN and infinities become null: strict JSON."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: finite_json(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [finite_json(v) for v in x]
    return x
