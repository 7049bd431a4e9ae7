"""Does the dashboard disturb the control loops, and what does it cost? Three runs of the same rig
(``teleop up SCENARIO --duration S``, a fresh rig each time):

1. ``none``: ``--no-dashboard``;
2. ``dashboard``: the dashboard ``teleop up`` starts, no page open;
3. ``browser``: the same with a headless Chromium page open on it for the whole run (Debian's
   ``/usr/bin/chromium`` with software GL; the page renders the scene and charts as a person's would);
4. ``browser-nice`` (optional): the same with the browser at nice 19 — a stand-in for a browser on
   another machine, which a 2-core host running the whole rig cannot offer.

For each: each site's ``late_us`` over the steady part (rig time 3 s to the end − 1 s, from the MCAP
log the recorder writes): p50, p99 and misses (≥ 1 ms late) per 10k ticks; the dashboard process's CPU
(% of one core, psutil, over the same window) and its threads' share; the browser's CPU.

    python bench/bench_dashboard.py [--scenario paper_loss2] [--duration 20] [--runs none,dashboard,browser]
                                    [--set run.rate_hz=250] [--out FILE]

Run it on a quiet machine (``uptime``): it refuses to start above ``--max-load`` unless ``--force``.
Results: ``bench/results/dashboard.json`` and a table on stdout.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import psutil

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
RESULTS = HERE / "results"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless=new",
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def late_stats(log: Path, rig: str, t0: float, t1: float) -> dict[str, dict[str, float]]:
    sys.path.insert(0, str(REPO))
    from teleop.shared.log.mcaplog import iter_json

    late: dict[str, list[float]] = {"master": [], "slave": []}
    topics = [f"teleop/{rig}/{s}/state" for s in late]
    for topic, _lt, _pt, msg in iter_json(log, topics):
        if t0 <= msg["t"] < t1:
            late[topic.split("/")[2]].append(float(msg["late_us"]))
    out = {}
    for site, v in late.items():
        a = np.array(v)
        out[site] = {
            "ticks": int(a.size),
            "late_p50_us": round(float(np.percentile(a, 50)), 1) if a.size else float("nan"),
            "late_p99_us": round(float(np.percentile(a, 99)), 1) if a.size else float("nan"),
            "misses_per_10k": round(1e4 * float(np.mean(a >= 1000.0)), 1) if a.size else float("nan"),
        }
    return out


def _cpu_s(procs: list[psutil.Process]) -> float:
    t = 0.0
    for p in procs:
        try:
            c = p.cpu_times()
            t += c.user + c.system
        except psutil.Error:
            pass
    return t


def _threads(p: psutil.Process) -> dict[str, float]:
    out: dict[str, float] = {}
    try:
        for th in p.threads():
            try:
                name = Path(f"/proc/{p.pid}/task/{th.id}/comm").read_text().strip()
            except OSError:
                name = "?"
            out[name] = out.get(name, 0.0) + th.user_time + th.system_time
    except psutil.Error:
        pass
    return out


def one_run(kind: str, args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    rig = f"bd{uuid.uuid4().hex[:6]}"
    log = tmp / f"{kind}.mcap"
    port = free_port()
    argv = [
        sys.executable,
        "-m",
        "teleop.cli",
        "up",
        args.scenario,
        "--duration",
        str(args.duration),
        "--rig",
        rig,
        "--log",
        str(log),
        "--port",
        str(port),
        *[f"--set={x}" for x in args.set],
    ]
    if kind == "none":
        argv.append("--no-dashboard")
    err = open(tmp / f"{kind}.stderr", "wb")  # noqa: SIM115 - closed below
    up = subprocess.Popen(argv, cwd=REPO, stdout=err, stderr=err, start_new_session=True)
    res: dict[str, Any] = {"kind": kind, "rig": rig}
    ctx = pw = None
    try:
        up_p = psutil.Process(up.pid)
        dash: psutil.Process | None = None
        t_start = time.monotonic()
        while time.monotonic() - t_start < 120 and up.poll() is None:
            kids = up_p.children()
            if kind != "none":
                dash = next((k for k in kids if "dashboard" in k.cmdline()), None)
            if "all processes are up" in (tmp / f"{kind}.stderr").read_text(errors="replace"):
                break
            time.sleep(0.2)
        t_up = time.monotonic()
        browser: list[psutil.Process] = []
        if kind.startswith("browser"):
            from playwright.sync_api import sync_playwright

            pw = sync_playwright().start()
            ctx = pw.chromium.launch_persistent_context(
                tempfile.mkdtemp(dir=tmp),
                executable_path=CHROMIUM,
                headless=True,
                args=CHROMIUM_ARGS,
                viewport={"width": 1440, "height": 900},
            )
            page = ctx.new_page()
            page.goto(f"http://127.0.0.1:{port}")
            browser = psutil.Process(os.getpid()).children(recursive=True)
            browser = [b for b in browser if "chrom" in b.name().lower()]
            if kind == "browser-nice":  # the page competes for the CPU only with what the rig leaves
                for b in browser:
                    b.nice(19)
        # The steady window: rig t in [3, duration − 1] ≈ wall [t_up + 3 − startup, ...]; measure CPU over
        # the middle of the run (the master starts last, t = 0 about 1 s after "all processes are up").
        time.sleep(max(0.0, 4.0 - (time.monotonic() - t_up)))
        window = max(2.0, args.duration - 6.0)
        c0 = _cpu_s([dash]) if dash else 0.0
        th0 = _threads(dash) if dash else {}
        b0 = _cpu_s(browser)
        time.sleep(window)
        c1 = _cpu_s([dash]) if dash else 0.0
        th1 = _threads(dash) if dash else {}
        b1 = _cpu_s(browser)
        if dash:
            res["dashboard_cpu_pct"] = round(100 * (c1 - c0) / window, 1)
            res["dashboard_threads_pct"] = {
                k: round(100 * (th1.get(k, 0.0) - th0.get(k, 0.0)) / window, 1)
                for k in th1
                if th1.get(k, 0.0) - th0.get(k, 0.0) > 0.005 * window
            }
        if browser:
            res["browser_cpu_pct"] = round(100 * (b1 - b0) / window, 1)
        if ctx is not None:
            ctx.close()
            ctx = None
        rc = up.wait(args.duration + 90)
        res["up_rc"] = rc
    finally:
        if ctx is not None:
            ctx.close()
        if pw is not None:
            pw.stop()
        if up.poll() is None:
            up.send_signal(signal.SIGINT)
            try:
                up.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(up.pid, signal.SIGKILL)
        err.close()
    res["sites"] = late_stats(log, rig, 3.0, args.duration - 1.0)
    res["load_avg_1m_after"] = round(os.getloadavg()[0], 2)
    return res


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="paper_loss2")
    p.add_argument("--duration", type=float, default=20.0, help="rig time per run (s)")
    p.add_argument("--runs", default="none,dashboard,browser", help="runs in order (repeat a name to repeat it)")
    p.add_argument(
        "--set", metavar="KEY=VALUE", action="append", default=[], help="scenario override, e.g. run.rate_hz=250"
    )
    p.add_argument("--max-load", type=float, default=1.5)
    p.add_argument("--force", action="store_true")
    p.add_argument("--out", type=Path, default=RESULTS / "dashboard.json")
    args = p.parse_args()
    load = os.getloadavg()[0]
    if load > args.max_load and not args.force:
        print(f"load average {load:.2f} > {args.max_load}: the numbers would be someone else's (use --force)")
        return 2
    results = {
        "load_avg_1m_before": round(load, 2),
        "scenario": args.scenario,
        "set": args.set,
        "duration_s": args.duration,
        "cpus": os.cpu_count(),
        "runs": [],
    }
    with tempfile.TemporaryDirectory(prefix="bench-dash-") as d:
        for kind in args.runs.split(","):
            r = one_run(kind, args, Path(d))
            results["runs"].append(r)
            print(json.dumps(r), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print()
    print(
        f"{'run':<10} {'master p50/p99 late_us':>24} {'slave p50/p99 late_us':>24} {'misses/10k m,s':>16} "
        f"{'dashboard CPU':>14} {'browser CPU':>12}"
    )
    for r in results["runs"]:
        m, s = r["sites"]["master"], r["sites"]["slave"]
        print(
            f"{r['kind']:<10} {m['late_p50_us']:>11} / {m['late_p99_us']:<10} {s['late_p50_us']:>11} / "
            f"{s['late_p99_us']:<10} {m['misses_per_10k']:>7},{s['misses_per_10k']:<7} "
            f"{str(r.get('dashboard_cpu_pct', '–')) + ' %':>14} {str(r.get('browser_cpu_pct', '–')) + ' %':>12}"
        )
    print(f"\nresults: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
