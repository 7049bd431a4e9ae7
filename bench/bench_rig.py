"""Benchmark of the whole live rig on this machine: ``teleop up`` (router, relay, master, slave, recorder;
``--dashboard`` adds the dashboard) at ``--rate-hz``, then, in the same run, the bare-Zenoh baseline
(``bench_zenoh_baseline.py``) so the stack's latency overhead is a ratio.

    python bench/bench_rig.py [--rates 1000,2000,4000] [--repeat 3] [--duration 30] [--rt-priority 10|0] [--spin-us 50]

Measured per rate, over the steady part of the run (rig time 2 s to the end − 1 s):

- each site's ``late_us`` (how late its tick started; from the log): p50, p99, misses (≥ 1 ms late) per
  10k ticks, ticks skipped (a site more than 1 s behind), and the time from the tick's start to its
  wave's put (the site's own summary);
- one-way latency master → relay → slave (and back) from timestamps: a probe process subscribed to
  ``channel/to_slave`` and ``channel/to_master`` (the sites' keys, on the same host) stamps each packet
  on arrival; the relay's attachment carries the origin site's send stamp and its own (same host
  clock), so the path splits into its two hops;
- CPU per process (psutil, % of one core), and split into its Python threads and Zenoh's runtime
  threads (by thread name);
- the baseline's one-way latency (run right after the rig, ``--baseline after``; ``concurrent`` runs it
  alongside, at the rig's scheduling and in phase with it — each bare packet leaves ``--align-offset-us``
  after a tick, when the master puts its wave — which loads the machine with three more 1 kHz
  processes), and the ratio rig / baseline.

``--null-relay`` runs the same rig with a relay that forwards every wave as it came (plus ``"L": 1.0``)
and does no work of its own (``bench/null_relay/sitecustomize.py``): the floor any relay could reach.

Run it when the machine is quiet (``uptime``): it refuses to start above a load of ``--max-load``
unless ``--force``. Results: ``bench/results/rig_<rate>hz[_tag].json``, and a summary on stdout.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import struct
import subprocess
import sys
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import psutil

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
RESULTS = HERE / "results"
STAMP2 = struct.Struct("<qq")
ROLES = ("router", "recorder", "channel", "slave", "master", "dashboard")


def probe(args: argparse.Namespace) -> int:
    """Subscribe to the relay's outputs and stamp every arrival (callback: nothing else). The relay's
    attachment carries its own send stamp and the origin site's, so this is all the probe needs."""
    import zenoh

    stop = [False]

    def handler(signum: int, frame: Any) -> None:
        stop[0] = True

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    if args.rt_priority:  # like the sites: the probe stands in for the slave's receiving side
        from teleop.shared.runtime.ticker import set_realtime

        set_realtime(args.rt_priority)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
    rows: dict[str, list[tuple[int, int, int, int]]] = {}
    s = zenoh.open(conf)
    try:
        subs = []
        for name in ("channel/to_slave", "channel/to_master"):
            out: list[tuple[int, int, int, int]] = []
            rows[name] = out

            def cb(sample: Any, out: list[tuple[int, int, int, int]] = out) -> None:
                now = time.time_ns()
                att = sample.attachment
                relay_sent, origin_sent = STAMP2.unpack_from(att.to_bytes()) if att is not None else (0, 0)
                b = sample.payload.to_bytes()
                i = b.find(b'"seq":')
                j = b.find(b",", i)
                out.append((int(b[i + 6 : j]), origin_sent, relay_sent, now))

            subs.append(s.declare_subscriber(f"teleop/{args.rig}/{name}", cb))
        while not stop[0]:
            time.sleep(0.1)
        for sub in subs:
            sub.undeclare()
    finally:
        s.close()
    Path(args.out).write_text(json.dumps(rows))
    return 0


def _step(seq: np.ndarray) -> int:
    """Ticks between consecutive states (the smallest rise; 0 for fewer than two)."""
    d = np.diff(seq)
    return int(d[d > 0].min()) if d.size and (d > 0).any() else 0


def _pct(a: np.ndarray, q: float) -> float:
    return round(float(np.percentile(a, q)), 1) if a.size else float("nan")


def _latency(rows: dict[str, list[list[int]]], dst: str, t0_ns: int, t1_ns: int) -> dict[str, Any]:
    """Origin site's send stamp → the relay's send stamp → the probe's arrival, per packet (µs)."""
    a, h1 = [], []
    for _seq, origin, relay_sent, arrived in rows[dst]:
        if origin and t0_ns <= origin <= t1_ns:
            a.append(arrived - origin)
            h1.append(relay_sent - origin)
    one = np.array(a) / 1000.0
    hop = np.array(h1) / 1000.0
    return {
        "n": int(one.size),
        "p50_us": _pct(one, 50),
        "p99_us": _pct(one, 99),
        "mean_us": round(float(one.mean()), 1) if one.size else float("nan"),
        "to_relay_send_p50_us": _pct(hop, 50),
        "to_relay_send_p99_us": _pct(hop, 99),
    }


def _first_hop(log: Path, rig: str, t0_ns: int, t1_ns: int) -> dict[str, Any]:
    """Site's put → the relay's put of the same packet, per direction (µs), from the log's publish
    times (each is its sender's own stamp): needs no probe, so it is also measured without one."""
    from teleop.shared.log.mcaplog import iter_json

    sent: dict[str, dict[int, int]] = {"master": {}, "slave": {}}
    forwarded: dict[str, dict[int, int]] = {"master": {}, "slave": {}}
    origin_of = {"to_slave": "master", "to_master": "slave"}
    for topic, _lt, pt, msg in iter_json(log):
        parts = topic.split("/")
        if len(parts) != 4 or parts[1] != rig or not t0_ns <= pt <= t1_ns:
            continue
        if parts[3] == "wave" and parts[2] in sent:
            sent[parts[2]][msg["seq"]] = pt
        elif parts[2] == "channel" and parts[3] in origin_of:
            forwarded[origin_of[parts[3]]][msg["seq"]] = pt
    out: dict[str, Any] = {}
    for site in sent:
        d = np.array([forwarded[site][k] - t for k, t in sent[site].items() if k in forwarded[site]]) / 1000.0
        out[f"{site}_to_relay_send"] = {"n": int(d.size), "p50_us": _pct(d, 50), "p99_us": _pct(d, 99)}
    return out


def _children(pid: int) -> dict[str, psutil.Process]:
    out = {}
    for c in psutil.Process(pid).children(recursive=True):
        try:
            cmd = c.cmdline()
        except psutil.Error:
            continue
        for role in ROLES:
            key = "record" if role == "recorder" else role
            if key in cmd[3:4]:
                out[role] = c
    return out


def _thread_name(pid: int, tid: int) -> str:
    try:
        return Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
    except OSError:  # gone meanwhile
        return ""


def _cpu(procs: dict[str, psutil.Process]) -> dict[str, tuple[float, float]]:
    """CPU seconds so far of each process: (all its threads, its Python threads). Python's threads
    (the main one and those zenoh-python runs callbacks on) keep the interpreter's name; Zenoh's
    runtime names its own (tx-0, rx-0, net-0, acc-0, app-0)."""
    out = {}
    for role, p in procs.items():
        try:
            t = p.cpu_times()
            main = _thread_name(p.pid, p.pid)
            py = sum(th.user_time + th.system_time for th in p.threads() if _thread_name(p.pid, th.id) == main)
            out[role] = (t.user + t.system, py)
        except psutil.Error:
            pass
    return out


def _cpu_percent(
    cpu0: dict[str, tuple[float, float]], cpu1: dict[str, tuple[float, float]], wall_s: float
) -> tuple[dict[str, float], dict[str, dict[str, float]]]:
    """% of one core over ``wall_s`` per role: the whole process, and split into its Python threads
    and Zenoh's."""
    total: dict[str, float] = {}
    split: dict[str, dict[str, float]] = {}
    for r in cpu0:
        if r not in cpu1:
            continue
        all_s, main_s = cpu1[r][0] - cpu0[r][0], cpu1[r][1] - cpu0[r][1]
        total[r] = round(100.0 * all_s / wall_s, 1)
        split[r] = {"python": round(100.0 * main_s / wall_s, 1), "zenoh": round(100.0 * (all_s - main_s) / wall_s, 1)}
    return total, split


def _epoch_from(stderr: Path, up: subprocess.Popen[bytes], deadline: float) -> int:
    """The rig's epoch, from the master's status line ("new rig, epoch_ns N") in up's output."""
    while time.monotonic() < deadline and up.poll() is None:
        text = stderr.read_text(errors="replace")
        if "epoch_ns " in text:
            return int(text.split("epoch_ns ", 1)[1].split()[0].strip(",}"))
        time.sleep(0.1)
    raise RuntimeError(f"no epoch in {stderr}")


def _baseline_argv(rate: float, duration: float, out: Path, extra: list[str]) -> list[str]:
    cmd = [sys.executable, str(HERE / "bench_zenoh_baseline.py"), "--rate-hz", str(rate)]
    return [*cmd, "--duration", str(duration), "--out", str(out), *extra]


def run_rate(args: argparse.Namespace, rate: float) -> dict[str, Any]:
    from teleop.shared.log.mcaplog import iter_json

    rig = f"bench{uuid.uuid4().hex[:6]}"
    tmp = Path(args.workdir) / rig
    tmp.mkdir(parents=True, exist_ok=True)
    log = tmp / "rig.mcap"
    teleop = [sys.executable, "-m", "teleop.cli"]
    up_argv = [
        *teleop,
        "up",
        args.scenario,
        "--duration",
        str(args.duration),
        "--log",
        str(log),
        "--rig",
        rig,
        f"--set=run.rate_hz={rate}",
        *(f"--set={kv}" for kv in args.set),
    ]
    if not args.dashboard:
        up_argv.append("--no-dashboard")
    else:
        up_argv += ["--port", str(args.port)]
    up_argv += ["--rt-priority", str(args.rt_priority)]  # explicit: up's own default is 10
    if args.spin_us is not None:
        up_argv += ["--spin-us", str(args.spin_us)]
    flag = "1" if args.express else "0"
    env = os.environ | {"TELEOP_EXPRESS": flag, "BASELINE_EXPRESS": flag}
    if args.null_relay:  # bench/null_relay/sitecustomize.py: the relay forwards as is
        env["PYTHONPATH"] = os.pathsep.join([str(HERE / "null_relay"), *filter(None, [env.get("PYTHONPATH")])])
    up_err = open(tmp / "up.stderr", "wb")  # noqa: SIM115 - closed after the run
    up = subprocess.Popen(up_argv, cwd=REPO, start_new_session=True, stderr=up_err, env=env)
    extra: list[subprocess.Popen[bytes]] = []
    probe: subprocess.Popen[bytes] | None = None
    try:
        deadline = time.monotonic() + 120
        kids: dict[str, psutil.Process] = {}
        while time.monotonic() < deadline and up.poll() is None:
            kids = _children(up.pid)
            if {"channel", "router", "recorder", "slave"} <= set(kids):
                break
            time.sleep(0.2)
        cmd = kids["channel"].cmdline()
        relay_ep = cmd[cmd.index("--listen") + 1]
        rcmd = kids["router"].cmdline()
        router_ep = rcmd[rcmd.index("--listen") + 1]
        probe_out = tmp / "probe.json"
        probe_argv = [sys.executable, __file__, "probe", "--rig", rig, "--connect", router_ep, "--connect", relay_ep]
        probe_argv += ["--out", str(probe_out), "--rt-priority", str(args.rt_priority)]
        if not args.no_probe:
            probe = subprocess.Popen(probe_argv, cwd=REPO, env=env, start_new_session=True)
        while time.monotonic() < deadline and "master" not in kids and up.poll() is None:
            time.sleep(0.2)
            kids = _children(up.pid)
        base_out = tmp / "baseline.json"
        epoch_ns = _epoch_from(tmp / "up.stderr", up, deadline)
        if args.baseline == "concurrent":
            # In phase with the rig: each bare packet leaves when the master puts its wave (its
            # tick-to-put p50 in the last runs), so both compete for the same cores at the same moment.
            aligned = ["--rt-priority", str(args.rt_priority), "--align-epoch-ns", str(epoch_ns)]
            aligned += ["--align-offset-us", str(args.align_offset_us)]
            argv = _baseline_argv(rate, max(5.0, args.duration - 4), base_out, aligned)
            extra.append(subprocess.Popen(argv, cwd=REPO, env=env, start_new_session=True, stdout=subprocess.DEVNULL))
        t0_ns, t1_ns = epoch_ns + 2_000_000_000, epoch_ns + round((args.duration - 1.0) * 1e9)
        time.sleep(max(0.0, (t0_ns - time.time_ns()) / 1e9))  # the steady part: t from 2 s to D − 1 s
        kids = _children(up.pid)
        cpu0, w0 = _cpu(kids), time.monotonic()
        time.sleep(max(0.0, (t1_ns - time.time_ns()) / 1e9))
        cpu1, w1 = _cpu(kids), time.monotonic()
        rc = up.wait(120)
    finally:
        if up.poll() is None:
            up.send_signal(signal.SIGINT)
            up.wait(60)
        if probe is not None and probe.poll() is None:  # (the baseline ends by itself)
            probe.send_signal(signal.SIGINT)
        for p in [*([probe] if probe is not None else []), *extra]:
            p.wait(120)
        up_err.close()
    if args.baseline == "after":
        argv = _baseline_argv(rate, args.duration, base_out, [])
        subprocess.run(argv, cwd=REPO, env=env, check=True, stdout=subprocess.DEVNULL)
    cpu, cpu_split = _cpu_percent(cpu0, cpu1, w1 - w0)
    sites: dict[str, Any] = {}
    late: dict[str, list[float]] = {"master": [], "slave": []}
    seqs: dict[str, list[int]] = {"master": [], "slave": []}
    skipped = {"master": 0, "slave": 0}
    stopped: dict[str, Any] = {}
    forwarded = [0, 0]  # packets on channel/to_*, and those with L exactly 1 (all of them for --null-relay)
    for topic, _lt, _pt, msg in iter_json(log):
        parts = topic.split("/")
        if parts[-2] == "channel" and parts[-1] in ("to_slave", "to_master"):
            forwarded[0] += 1
            forwarded[1] += msg.get("L") == 1.0
        if parts[-1] == "state" and parts[-2] in late and 2.0 <= msg["t"] <= args.duration - 1.0:
            late[parts[-2]].append(msg["late_us"])
            seqs[parts[-2]].append(msg["seq"])
        elif parts[-1] == "events" and msg.get("event") == "skipped ticks" and msg.get("source") in skipped:
            skipped[msg["source"]] += int(msg["detail"]["count"])
        elif parts[-1] == "events" and msg.get("event") == "stopped":
            stopped[msg.get("source", "?")] = msg.get("detail")
    steps: dict[str, int] = {}  # ticks between a site's states (live.state_hz; 0: fewer than two)
    for site, values in late.items():
        a = np.array(values)
        seq = np.array(sorted(seqs[site]))
        step = steps[site] = _step(seq)
        sites[site] = {
            "ticks": int(a.size),
            "late_p50_us": _pct(a, 50),
            "late_p99_us": _pct(a, 99),
            "late_max_us": round(float(a.max()), 1) if a.size else float("nan"),
            "misses": int(np.sum(a >= 1000.0)),
            "misses_per_10k": round(1e4 * float(np.mean(a >= 1000.0)), 2) if a.size else float("nan"),
            # states every `step` ticks (live.state_hz): a gap is a missing multiple of it
            "seq_gaps": int(np.sum(np.diff(seq) // step - 1)) if step else 0,
            "skipped_ticks": skipped[site],
            "tick_to_wave_sent_p50_us": (stopped.get(site) or {}).get("wave_sent_p50_us"),
            "tick_to_wave_sent_p99_us": (stopped.get(site) or {}).get("wave_sent_p99_us"),
        }
    # The sites' own summaries (their "stopped" line on up's stderr) cover every tick, also when the
    # recorder, at normal priority, was starved and its log is incomplete (2 and 4 kHz).
    expected = rate * (args.duration - 3.0)
    for site, own in _own_summaries(tmp / "up.stderr").items():
        if site in sites:
            sites[site]["own_summary"] = {
                "ticks": own.get("ticks"),
                "late_p99_us": own.get("late_p99_us"),
                "misses": own.get("misses"),
                "misses_per_10k": round(1e4 * own["misses"] / own["ticks"], 2) if own.get("ticks") else None,
            }
            sites[site]["tick_to_wave_sent_p50_us"] = own.get("wave_sent_p50_us")
            sites[site]["tick_to_wave_sent_p99_us"] = own.get("wave_sent_p99_us")
    for site in sites:
        every = steps[site] or 1
        sites[site]["log_fraction"] = round(sites[site]["ticks"] * every / expected, 3) if expected > 0 else None
    lat: dict[str, Any] = {"first_hop_from_log": _first_hop(log, rig, t0_ns, t1_ns)}
    if probe is not None:
        rows = json.loads((tmp / "probe.json").read_text())
        lat["master_to_slave"] = _latency(rows, "channel/to_slave", t0_ns, t1_ns)
        lat["slave_to_master"] = _latency(rows, "channel/to_master", t0_ns, t1_ns)
    base = json.loads(base_out.read_text()) if base_out.exists() else None
    res: dict[str, Any] = {
        "rate_hz": rate,
        "duration_s": args.duration,
        "scenario": args.scenario,
        "overrides": args.set,
        "up_exit": rc,
        "dashboard": bool(args.dashboard),
        "express": bool(args.express),
        "null_relay": bool(args.null_relay),
        "forwarded_with_L_1": forwarded[1],
        "forwarded": forwarded[0],
        "spin_us": args.spin_us,
        "rt_priority": args.rt_priority,
        "load_before": args.load_before,
        "machine": {"cpus": os.cpu_count()},
        "sites": sites,
        "latency": lat,
        "cpu_percent": cpu,
        "cpu_split_percent": cpu_split,
        "baseline": base,
        "log_dir": str(tmp),
        "window_ns": [t0_ns, t1_ns],
    }
    if base and "master_to_slave" in lat:
        res["overhead_ratio_p50"] = round(lat["master_to_slave"]["p50_us"] / base["one_way_p50_us"], 2)
        res["overhead_ratio_p99"] = round(lat["master_to_slave"]["p99_us"] / base["one_way_p99_us"], 2)
    return res


def _own_summaries(stderr: Path) -> dict[str, dict[str, Any]]:
    """site → the JSON of its ``[site] t=… stopped: {…}`` line (all of its ticks, start-up included)."""
    out: dict[str, dict[str, Any]] = {}
    if not stderr.exists():
        return out
    for line in stderr.read_text(errors="replace").splitlines():
        for site in ("master", "slave"):
            head = f"[{site}] "
            if line.startswith(head) and " stopped: {" in line:
                with contextlib.suppress(ValueError):
                    out[site] = json.loads(line.split(" stopped: ", 1)[1])
    return out


def main(argv: list[str] | None = None) -> int:
    if argv is None:
        argv = sys.argv[1:]
    if argv[:1] == ["probe"]:
        pp = argparse.ArgumentParser()
        pp.add_argument("--rig", required=True)
        pp.add_argument("--connect", action="append", default=[])
        pp.add_argument("--out", required=True)
        pp.add_argument("--rt-priority", type=int, default=0)
        return probe(pp.parse_args(argv[1:]))
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rates", default="1000", help="comma-separated rates in Hz (default 1000)")
    p.add_argument("--duration", type=float, default=30.0, help="seconds of rig time per rate (default 30)")
    p.add_argument("--scenario", default="paper_loss2")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scenario override for the rig")
    p.add_argument("--baseline", choices=("concurrent", "after", "none"), default="after")
    p.add_argument("--align-offset-us", type=float, default=85.0, help="concurrent baseline: µs after each tick")
    p.add_argument(
        "--no-probe",
        action="store_true",
        help="no probe (a third subscriber on the relay's outputs): only the first hop's latency, from the log",
    )
    p.add_argument("--dashboard", action="store_true", help="also run the dashboard (port --port)")
    p.add_argument("--port", type=int, default=18480)
    p.add_argument("--rt-priority", type=int, default=10, help="SCHED_FIFO for sites and relay (0: normal)")
    p.add_argument("--spin-us", type=float, help="the sites' spin before each deadline (default: theirs, 200)")
    p.add_argument("--express", action="store_true", help="express (unbatched) data path, rig and baseline")
    p.add_argument(
        "--null-relay",
        action="store_true",
        help="the relay forwards every wave as it came, with no work of its own (the floor a relay could reach)",
    )
    p.add_argument("--max-load", type=float, default=0.7, help="refuse to start above this 1-min load")
    p.add_argument("--force", action="store_true")
    p.add_argument("--repeat", type=int, default=1, help="runs per rate, in one result file (default 1)")
    p.add_argument("--tag", default="", help="suffix of the result files")
    p.add_argument("--workdir", default="/tmp/teleop-bench")
    args = p.parse_args(argv)
    load = os.getloadavg()[0]
    args.load_before = load
    if load > args.max_load and not args.force:
        print(f"load average {load:.2f} > {args.max_load}: the machine is busy; try later or --force", file=sys.stderr)
        return 2
    if args.repeat < 1:
        p.error(f"--repeat: at least 1, got {args.repeat}")
    RESULTS.mkdir(exist_ok=True)
    for rate in [float(x) for x in args.rates.split(",")]:
        runs = []
        for _ in range(args.repeat):
            res = run_rate(args, rate)
            runs.append(res)
            print(
                json.dumps(
                    {k: res[k] for k in ("rate_hz", "sites", "latency", "cpu_percent", "cpu_split_percent")}
                    | {
                        "baseline": res["baseline"] and {k: v for k, v in res["baseline"].items() if k.endswith("_us")},
                        "overhead_ratio_p50": res.get("overhead_ratio_p50"),
                        "load_before": load,
                    },
                    indent=1,
                )
            )
        name = f"rig_{rate:g}hz{('_' + args.tag) if args.tag else ''}.json"
        out = runs[0] if len(runs) == 1 else {"repeat": len(runs), "runs": runs, "worst": _worst(runs)}
        (RESULTS / name).write_text(json.dumps(out, indent=2) + "\n")
    return 0


def _worst(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Over the runs of one rate, the worst site's misses per 10k ticks (its own count of every tick)
    and the smallest share of the log kept: the figures a rate is judged by."""
    misses = [
        max((r["sites"][s].get("own_summary") or {}).get("misses_per_10k") or 0.0 for s in r["sites"]) for r in runs
    ]
    kept = [min(r["sites"][s].get("log_fraction") or 0.0 for s in r["sites"]) for r in runs]
    return {
        "misses_per_10k": misses,
        "log_fraction": kept,
        "max_misses_per_10k": max(misses),
        "min_log_fraction": min(kept),
    }


if __name__ == "__main__":
    sys.exit(main())
