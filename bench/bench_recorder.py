"""Benchmark of the live recorder's per-message cost (not part of the test suite).

    python bench/bench_recorder.py [--repeats 5] [--seconds 6] [--baseline TREE_OR_REV] [--quick] [--out PATH]

What the recorder (``teleop record``) does for every Zenoh sample it takes: ``Recorder.write``
(decode, loss counting, rig-time stamps, the Foxglove topics it derives, MCAP writing), fed a
1 kHz, 1-DOF rig (``paper_loss2``) of ``--seconds`` rig seconds: per tick the 6 contract topics
(``master/wave``, ``slave/wave``, ``channel/to_slave``, ``channel/to_master``, ``master/state``,
``slave/state``; the relay's with ``L`` and 2 % dropped), ``channel/stats`` at 100 Hz, ``epoch`` at
1 Hz, two events a second, and the master's ``scenario`` once at the start. Attachments are those of
``teleop.shared.runtime.pubsub.Publisher``: 28 bytes (stamp + counter), 36 from the relay (+ origin stamp). Side by
side: the recorder without its Foxglove topics (``nofox``: the deriver never gets a geometry), and
the floor, ``teleop.shared.log.mcaplog.LogWriter.write`` alone, the same messages at the receipt time.

Each repeat is a fresh worker process (a warm-up pass of 1 rig second first) and reports: msgs/s
and µs/msg over the whole run (the 0.5 s flushes included, as ``Recorder.pump`` does them), and the
median and p99 of the per-call cost (each call timed with ``perf_counter_ns``; flushes excluded).
The result is the median of ``--repeats`` repeats (with min and max), and recorder/floor, the ratio
of the medians. ``--baseline`` measures an older tree too (a directory such as a checkout, or a git
revision extracted with ``git archive``), in workers alternating with the current tree's, so both see
the same load; p-values are two-sided Mann–Whitney U tests of the repeats (bench/bench_sim.py).

The machine is shared: the load average before and after is recorded; measure when ``uptime`` is
low. Results go to ``bench/results/recorder.json`` and a table to stdout; ``--quick`` (a short run,
one repeat, no file unless ``--out``) only checks that the script works.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
RESULTS = HERE / "results"
SCENARIO = REPO / "teleop" / "scenarios" / "paper_loss2.toml"
RATE_HZ = 1000
STATS_HZ = 100
FLUSH_S = 0.5  # Recorder's default flush_s
DROP_EVERY = 50  # the relay drops every 50th packet per direction (2 %)

# shared/runtime/stamps.py's attachment (module docstring): send stamp [+ origin stamp] + b"TLc1", publisher id, count.
_ATT1 = struct.Struct("<q4sQQ")
_ATT2 = struct.Struct("<qq4sQQ")
_MAGIC = b"TLc1"

# name → (unit, what, higher is better)
METRICS: dict[str, tuple[str, str, bool]] = {
    "recorder.msgs_per_s": ("msgs/s", "Recorder.write, whole run", True),
    "recorder.us_per_msg": ("µs", "Recorder.write, whole run, per message", False),
    "recorder.median_us": ("µs", "Recorder.write, per call, median", False),
    "recorder.p99_us": ("µs", "Recorder.write, per call, p99", False),
    "nofox.msgs_per_s": ("msgs/s", "Recorder.write without the Foxglove topics, whole run", True),
    "nofox.us_per_msg": ("µs", "Recorder.write without the Foxglove topics, per message", False),
    "nofox.median_us": ("µs", "Recorder.write without the Foxglove topics, per call, median", False),
    "nofox.p99_us": ("µs", "Recorder.write without the Foxglove topics, per call, p99", False),
    "floor.msgs_per_s": ("msgs/s", "LogWriter.write alone, whole run", True),
    "floor.us_per_msg": ("µs", "LogWriter.write alone, whole run, per message", False),
    "floor.median_us": ("µs", "LogWriter.write alone, per call, median", False),
    "floor.p99_us": ("µs", "LogWriter.write alone, per call, p99", False),
    "recorder.messages_in": ("msgs", "messages fed", True),
    "recorder.messages_written": ("msgs", "messages in the recorder's log (derived included)", True),
}


def _describe(samples: list[float]) -> dict[str, Any]:
    return {"median": statistics.median(samples), "min": min(samples), "max": max(samples), "samples": samples}


def _load_mann_whitney() -> Any:
    """bench/bench_sim.py's Mann–Whitney U test (one implementation)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_sim", HERE / "bench_sim.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.mann_whitney_p


# ---------------------------------------------------------------- the messages (pure, stdlib + msgspec)


def rig_messages(seconds: float, epoch_ns: int, latency_ns: int = 2_000_000) -> list[tuple[str, int, bytes, bytes]]:
    """(topic, receipt ns, payload, attachment) of ``seconds`` of a 1 kHz, 1-DOF rig, in arrival order."""
    import msgspec

    enc = msgspec.json.Encoder()
    rig = "bench"
    ids = {name: 1000 + i for i, name in enumerate(
        ("master/wave", "slave/wave", "channel/to_slave", "channel/to_master", "master/state", "slave/state",
         "channel/stats", "epoch", "events/master", "events/slave", "scenario"))}  # fmt: skip
    counts = dict.fromkeys(ids, 0)
    out: list[tuple[str, int, bytes, bytes]] = []

    def put(name: str, topic: str, t: float, payload: bytes, relayed: bool = False) -> None:
        sent = epoch_ns + round(t * 1e9)
        n = counts[name]
        counts[name] = n + 1
        if relayed:
            att = _ATT2.pack(sent, sent - 500_000, _MAGIC, ids[name], n)
        else:
            att = _ATT1.pack(sent, _MAGIC, ids[name], n)
        out.append((f"teleop/{rig}/{topic}", sent + latency_ns, payload, att))

    epoch = enc.encode({"epoch_ns": epoch_ns, "rate_hz": float(RATE_HZ), "n_joints": 1})
    put("epoch", "epoch", 0.0, epoch)
    fields = {"source": "teleop master", "scenario": "paper_loss2", "started_ns": str(epoch_ns), "host": "bench"}
    put("scenario", "scenario", 0.0, enc.encode({"toml": SCENARIO.read_text(), "provenance": fields}))
    for site in ("master", "slave"):
        put(f"events/{site}", "events", 0.0, enc.encode({"t": 0.0, "source": site, "event": "started", "detail": None}))
    ticks = round(seconds * RATE_HZ)
    for k in range(ticks):
        t = k / RATE_HZ
        q_m = 0.3 * math.sin(2 * math.pi * 0.5 * t)
        q_s = 0.3 * math.sin(2 * math.pi * 0.5 * (t - 0.004))
        qd_m, qd_s = 0.3 * math.pi * math.cos(math.pi * t), 0.3 * math.pi * math.cos(math.pi * (t - 0.004))
        for site, q, qd, sign in (("master", q_m, qd_m, 1.0), ("slave", q_s, qd_s, -1.0)):
            wave = {"seq": k, "t": t, "wave": [sign * (0.8 * qd + 0.1 * q)]}
            put(f"{site}/wave", f"{site}/wave", t, enc.encode(wave))
        for d, u in (("channel/to_slave", 0.8 * qd_m), ("channel/to_master", -0.8 * qd_s)):
            if k % DROP_EVERY != DROP_EVERY - 1:
                put(d, d, t + 0.001, enc.encode({"seq": k, "t": t, "wave": [u], "L": 1.0}), relayed=True)
        for site, q, qd in (("master", q_m, qd_m), ("slave", q_s, qd_s)):
            r = qd + q
            state = {"seq": k, "t": t, "q": [q], "qd": [qd], "r": [r], "tau": [-1.2 * r + 0.01 * q],
                     "f_ext": [0.5 * q if site == "slave" else 0.0], "x": [q], "stored": 0.5 * r * r,
                     "late_us": 20.0 + (k * 7919 % 100) / 7.0, "rx_age_us": 1000.0 + (k * 104729 % 300) / 3.0,
                     "rx_seq": k - 1, "peer": "ok"}  # fmt: skip
            put(f"{site}/state", f"{site}/state", t, enc.encode(state))
        if k % (RATE_HZ // STATS_HZ) == 0:
            stats = {"t": t, "L": 1.0, "L_to_master": 1.0, "delivered": 2 * k, "dropped": k // 25, "lost": 0,
                     "energy": 0.01 * t, "generated": 0.02 * t, "model": "periodic", "apply": "both", "rate": 0.02,
                     "period_s": 0.05, "delay_s": 0.001, "in_flight": 2}  # fmt: skip
            put("channel/stats", "channel/stats", t, enc.encode(stats))
        if k % RATE_HZ == 0 and k:
            put("epoch", "epoch", t, epoch)
        if k % (RATE_HZ // 2) == 250:
            site = "master" if k % RATE_HZ < 500 else "slave"
            ev = {"t": t, "source": site, "event": "peer ok", "detail": {"rx_seq": k - 1}}
            put(f"events/{site}", "events", t, enc.encode(ev))
    return out


# ---------------------------------------------------------------- one repeat (in the tree on sys.path)


def _as_attachment(att: bytes, zbytes: bool) -> Any:
    if not zbytes:
        return att
    import zenoh

    return zenoh.ZBytes(att)


def _percentile(sorted_v: list[int], p: float) -> float:
    return float(sorted_v[min(len(sorted_v) - 1, int(p * len(sorted_v)))])


def _timed(calls: Any, n: int, flush: Any, flush_every: int) -> dict[str, float]:
    """Run the n calls (each timed), flushing every ``flush_every``; µs per message and per call."""
    per = [0] * n
    clock = time.perf_counter_ns
    t0 = clock()
    for i, call in enumerate(calls):
        a = clock()
        call()
        per[i] = clock() - a
        if i % flush_every == flush_every - 1:
            flush()
    total = clock() - t0
    flush()
    per.sort()
    return {"us_per_msg": total / n / 1e3, "msgs_per_s": n / (total / 1e9), "median_us": _percentile(per, 0.5) / 1e3,
            "p99_us": _percentile(per, 0.99) / 1e3}  # fmt: skip


def measure_once(seconds: float, tmp: Path) -> dict[str, Any]:
    """One repeat of both measurements, with the tree first on sys.path."""
    import teleop.shared.runtime.stamps as bus
    from teleop.recorder.node import Recorder
    from teleop.shared.log.mcaplog import LogWriter

    zbytes = not hasattr(bus, "put_counter")  # an older tree's Recorder.write took the ZBytes itself
    flush_every = round(FLUSH_S * 6 * RATE_HZ)  # 0.5 s of the rig's ≈ 6 000 messages/s

    def run(seconds: float, name: str, foxglove: bool = True) -> tuple[dict[str, float], Recorder, int]:
        msgs = rig_messages(seconds, time.time_ns())
        if not zbytes:  # the format written here is the one teleop.shared.runtime.bus reads
            assert bus.put_counter(msgs[-1][3]) is not None and bus.send_time_ns(msgs[-1][3]) is not None
        rec = Recorder(tmp / f"{name}.mcap")
        if not foxglove:  # the deriver never gets a geometry: no /foxglove/* topic, no ghost
            rec._derive = lambda *a: None  # type: ignore[method-assign]
        feed = [(topic, ns, data, _as_attachment(att, zbytes)) for topic, ns, data, att in msgs]
        w = rec.write
        got = _timed(((lambda m=m: w(*m)) for m in feed), len(feed), rec.writer.flush, flush_every)
        rec.close()
        return got, rec, len(feed)

    run(1.0, "warm")
    rec_stats, rec, n_in = run(seconds, "recorder")
    nofox, _rec, _n = run(seconds, "nofox", foxglove=False)
    msgs = rig_messages(seconds, time.time_ns())
    lw = LogWriter(tmp / "floor.mcap")
    stamps = [bus.send_time_ns(_as_attachment(att, zbytes)) or ns for _t, ns, _d, att in msgs]
    ww = lw.write
    floor = _timed(
        ((lambda m=m, p=p: ww(m[0], m[2], m[1], p)) for m, p in zip(msgs, stamps, strict=True)),
        len(msgs), lw.flush, flush_every,
    )  # fmt: skip
    lw.close()
    out: dict[str, Any] = {f"recorder.{k}": v for k, v in rec_stats.items()}
    out |= {f"nofox.{k}": v for k, v in nofox.items()}
    out |= {f"floor.{k}": v for k, v in floor.items()}
    out["recorder.messages_in"] = n_in
    out["recorder.messages_written"] = sum(rec.counts.values())
    for p in tmp.glob("*.mcap"):
        p.unlink()
    return out


# ---------------------------------------------------------------- driver


def _tree_of(baseline: str, tmp: Path) -> tuple[Path, str]:
    """A directory to import the baseline from: the directory itself, or ``git archive`` of a revision."""
    if Path(baseline).is_dir():
        tree = Path(baseline).resolve()
        head = subprocess.run(["git", "-C", str(tree), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
        return tree, f"{tree} (commit {head.stdout.strip()})" if head.returncode == 0 else str(tree)
    rev = subprocess.run(["git", "rev-parse", "--short", baseline], cwd=REPO, capture_output=True, text=True,
                         check=True).stdout.strip()  # fmt: skip
    tree = tmp / "baseline"
    tree.mkdir()
    archive = subprocess.run(["git", "archive", rev], cwd=REPO, capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
    return tree, rev


def _worker(tree: Path, seconds: float, tmp: Path) -> dict[str, Any]:
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--seconds", str(seconds), "--tmp", str(tmp)]
    proc = subprocess.run(cmd, env=env, cwd=tree, capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        raise RuntimeError(f"worker in {tree} failed:\n{proc.stderr}")
    got: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    return got


def _git(*args: str) -> str:
    try:
        return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return ""


def _fmt(v: float, unit: str) -> str:
    return f"{v:,.0f}" if unit in ("msgs/s", "msgs") else f"{v:.2f}"


def _table(metrics: dict[str, Any], baseline: dict[str, Any] | None, comparisons: dict[str, Any]) -> str:
    head = f"{'metric':<28} {'unit':>6} {'median':>10} {'min':>10} {'max':>10}"
    if baseline:
        head += f" {'baseline':>10} {'new/old':>8} {'p':>6}"
    lines = [head, "-" * len(head)]
    for name, (unit, _what, _hib) in METRICS.items():
        m = metrics[name]
        cells = " ".join(f"{_fmt(m[k], unit):>10}" for k in ("median", "min", "max"))
        row = f"{name:<28} {unit:>6} {cells}"
        if baseline:
            c = comparisons.get(name, {})
            row += f" {_fmt(baseline[name]['median'], unit):>10} {c.get('ratio', math.nan):>7.2f}x"
            row += f" {c.get('p_value', math.nan):>6.3f}"
        lines.append(row)
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--repeats", type=int, default=5, help="repeats per measurement (default 5)")
    p.add_argument("--seconds", type=float, default=6.0, help="rig seconds of messages at 1 kHz (default 6)")
    p.add_argument("--baseline", metavar="TREE_OR_REV", help="also measure this older tree or commit, side by side")
    p.add_argument("--quick", action="store_true", help="a short run, one repeat: checks that the script works")
    p.add_argument("--out", type=Path, help="results file (default bench/results/recorder.json; none with --quick)")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--tmp", type=Path, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.quick:
        args.repeats, args.seconds = 1, 0.3
    if args.worker:  # one repeat in the tree on PYTHONPATH; JSON on the last stdout line
        print(json.dumps(measure_once(args.seconds, args.tmp or Path(tempfile.mkdtemp()))))
        return 0

    load_before = os.getloadavg()
    if load_before[0] > 0.75 * (os.cpu_count() or 1):
        print(f"warning: load average {load_before[0]:.1f} on {os.cpu_count()} cores: numbers will be noisy",
              file=sys.stderr)  # fmt: skip
    started = time.time()
    trees = {"current": REPO}
    samples: dict[str, dict[str, list[float]]] = {"current": {}}
    rev = ""
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        if args.baseline:
            trees["baseline"], rev = _tree_of(args.baseline, tmp)
            samples["baseline"] = {}
        for i in range(args.repeats):
            for k in trees if i % 2 == 0 else reversed(list(trees)):
                for name, v in _worker(trees[k], args.seconds, tmp).items():
                    samples[k].setdefault(name, []).append(v)
            print(f"  repeat {i + 1}/{args.repeats} done", file=sys.stderr)
    metrics = {k: _describe(v) for k, v in samples["current"].items()}
    ratio = metrics["recorder.us_per_msg"]["median"] / metrics["floor.us_per_msg"]["median"]
    comparisons: dict[str, Any] = {
        "recorder_vs_floor": {"what": "µs/msg of Recorder.write / µs/msg of LogWriter.write alone (medians)",
                              "ratio": ratio},
    }  # fmt: skip
    baseline_metrics = None
    if "baseline" in samples:
        mw = _load_mann_whitney()
        baseline_metrics = {k: _describe(v) for k, v in samples["baseline"].items()}
        for name in METRICS:
            if METRICS[name][0] == "msgs":
                continue
            new, old = metrics[name]["median"], baseline_metrics[name]["median"]
            comparisons[name] = {"ratio": new / old, "p_value": mw(samples["current"][name], samples["baseline"][name]),
                                 "test": "Mann-Whitney U, two-sided, current vs baseline"}  # fmt: skip
        old_ratio = baseline_metrics["recorder.us_per_msg"]["median"] / baseline_metrics["floor.us_per_msg"]["median"]
        comparisons["baseline_recorder_vs_floor"] = {"what": "the same ratio for the baseline", "ratio": old_ratio}
    result: dict[str, Any] = {
        "created": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "wall_s": time.time() - started,
        "git": {"commit": _git("rev-parse", "--short", "HEAD"),
                "dirty": bool(_git("status", "--porcelain", "--", "recorder/node.py", "shared"))},
        "host": {"python": sys.version.split()[0], "nproc": os.cpu_count()},
        "load_average": {"before": list(load_before), "after": list(os.getloadavg())},
        "config": {"seconds": args.seconds, "rate_hz": RATE_HZ, "stats_hz": STATS_HZ, "repeats": args.repeats,
                   "quick": args.quick, "flush_s": FLUSH_S, "scenario": str(SCENARIO.relative_to(REPO))},
        "metrics": {k: metrics[k] | {"unit": METRICS[k][0], "what": METRICS[k][1]} for k in METRICS},
        "comparisons": comparisons,
    }  # fmt: skip
    if baseline_metrics is not None:
        result["baseline"] = {"tree": rev, "metrics": baseline_metrics}
    print(_table(metrics, baseline_metrics, comparisons))
    print(f"\nrecorder / floor: {ratio:.2f}x")
    if "baseline_recorder_vs_floor" in comparisons:
        print(f"baseline recorder / floor: {comparisons['baseline_recorder_vs_floor']['ratio']:.2f}x")
    print(f"load average before {load_before[0]:.2f}, after {os.getloadavg()[0]:.2f}")
    out = args.out if args.out is not None else (None if args.quick else RESULTS / "recorder.json")
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=2) + "\n")
        print(f"results: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
