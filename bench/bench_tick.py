"""Benchmark of one live site tick, split into its parts, and of the Zenoh put it ends with (not part
of the test suite).

    python bench/bench_tick.py [--ticks 20000] [--quick] [--out PATH]

Two measurements, in one process, on loopback only:

- **the tick's work without the network**: the master of ``paper_loss2`` (1-DOF) ticked as
  ``SiteLoop.run`` (``shared/runtime/live_site.py``) ticks it, each part timed: ``offer`` (one received
  wave checked and queued, ``check_wave``), ``take`` (the receive rule), ``force`` (the operator's
  F_h), ``step`` (control and integration, ``SiteModel.step``), ``wave_encode`` (the outgoing
  ``WavePacket``), ``state_encode`` (the ``SiteState``); ``work`` is offer through wave_encode, what
  lies between a tick's start and its wave's put. The floor is the same law per tick in a plain
  compiled loop (``bench/sim_floor.py``), so ``work_vs_floor`` says how far the Python tick is from
  the law's own cost;
- **the put**: a publisher configured as the sites' wave publisher (``shared/runtime/pubsub.py``),
  putting a wave-sized payload with its attachment once a millisecond, to 0, 1 and 2 subscriber
  sessions connected over TCP loopback (a master's wave has two: the relay and the recorder). Its
  p50 is the floor of "Python does only the put".

Results: ``bench/results/tick.json`` and a table on stdout. ``--quick`` (few ticks, no file unless
``--out``) only checks that the script works. Run it on a quiet machine (``uptime``).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

PARTS = ("offer", "take", "force", "step", "wave_encode", "state_encode")


def _pct(values: list[float]) -> dict[str, float]:
    a = np.array(values)
    return {"p50_us": float(np.percentile(a, 50)), "p99_us": float(np.percentile(a, 99))}


def tick_parts(n_ticks: int) -> dict[str, dict[str, float]]:
    """Each part of the master's tick, in µs (p50, p99 over ``n_ticks``)."""
    from teleop.master_site.site import MasterSite
    from teleop.shared.core.messages import SiteState, WavePacket, encode
    from teleop.shared.runtime.live_site import Receiver, load_live_scenario

    s = load_live_scenario("paper_loss2", [])
    dt_s = s.run.dt_s
    site = MasterSite(s, "paper_loss2", [], 1.0)
    site.warm_up()
    model = site.model
    rx = Receiver(model.n, dt_s, s.live.grace_ticks, s.channel.on_missing == "hold", s.live.watchdog_ms, 1000)
    incoming = [encode(WavePacket(k, k * dt_s, [0.01 * math.sin(k * dt_s)])) for k in range(n_ticks + 1)]
    times: dict[str, list[float]] = {p: [] for p in (*PARTS, "work")}
    clock = time.perf_counter_ns
    for k in range(1, n_ticks + 1):
        t = k * dt_s
        c0 = clock()
        now = time.monotonic_ns()
        rx.offer(incoming[k - 1], k, now)
        c1 = clock()
        used, used_t, w, peer_ok = rx.take(k, now)
        c2 = clock()
        f_task = site.force(k, t)
        c3 = clock()
        q, qd = model.q, model.qd
        tau, wave, r, x, stored = model.step(w, f_task)
        c4 = clock()
        encode(WavePacket(k, t, wave.tolist()))
        c5 = clock()
        f_ext = site.reported_force(f_task, q, qd, tau)
        encode(
            SiteState(
                seq=k, t=t, q=q.tolist(), qd=qd.tolist(), r=r.tolist(), tau=tau.tolist(), f_ext=f_ext.tolist(),
                x=x.tolist(), stored=stored, late_us=0.0, rx_age_us=(t - used_t) * 1e6 if used >= 0 else -1.0,
                rx_seq=used, peer="ok" if peer_ok else "gone",
            )
        )  # fmt: skip
        c6 = clock()
        spans = zip((*PARTS, "work"), (c0, c1, c2, c3, c4, c5, c0), (c1, c2, c3, c4, c5, c6, c5), strict=True)
        for part, a, b in spans:
            times[part].append((b - a) / 1000.0)
    return {p: _pct(v) for p, v in times.items()}


def floor_us_per_tick(duration_s: float) -> float:
    """µs a tick of the same 1-DOF law in a plain compiled loop (``bench/sim_floor.py``)."""
    import sim_floor

    from teleop.shared.core.config import load_scenario

    s = load_scenario(REPO / "teleop" / "scenarios" / "paper_loss2.toml", [f"run.duration_s={duration_s}"])
    return 1e6 / sim_floor.floor_steps_per_s(s)


def put_floor(n_puts: int, subscribers: int) -> dict[str, Any]:
    """µs of one wave put (p50, p99) to ``subscribers`` sessions on TCP loopback, once a millisecond."""
    import zenoh

    from teleop.shared.core.messages import WavePacket, encode
    from teleop.shared.runtime.ports import free_port
    from teleop.shared.runtime.pubsub import Publisher

    def config(listen: str | None = None, connect: str | None = None) -> zenoh.Config:
        c = zenoh.Config()
        c.insert_json5("scouting/multicast/enabled", "false")
        if listen:
            c.insert_json5("listen/endpoints", json.dumps([listen]))
        if connect:
            c.insert_json5("connect/endpoints", json.dumps([connect]))
        return c

    ep = f"tcp/127.0.0.1:{free_port()}"
    pub_session = zenoh.open(config(listen=ep))
    subs_sessions = [zenoh.open(config(connect=ep)) for _ in range(subscribers)]
    try:
        subs = [z.declare_subscriber("bench/tick/wave", zenoh.handlers.RingChannel(64)) for z in subs_sessions]
        pub = Publisher(pub_session, "bench/tick/wave", realtime=True)
        payload = encode(WavePacket(1, 0.001, [0.01]))
        time.sleep(1.0)  # the subscribers' declarations reach the publisher
        out: list[float] = []
        received = [0] * subscribers
        for _ in range(n_puts):
            c0 = time.perf_counter_ns()
            pub.put(payload)
            out.append((time.perf_counter_ns() - c0) / 1000.0)
            time.sleep(0.001)
            for i, sub in enumerate(subs):
                while sub.try_recv() is not None:
                    received[i] += 1
        pub.undeclare()
        return _pct(out) | {"subscribers": subscribers, "received_fraction": [r / n_puts for r in received]}
    finally:
        for z in subs_sessions:
            z.close()
        pub_session.close()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--ticks", type=int, default=20000, help="ticks (and puts) measured (default 20000)")
    p.add_argument("--quick", action="store_true", help="few ticks: checks that the script works")
    p.add_argument("--out", type=Path, help="results file (default bench/results/tick.json; none with --quick)")
    args = p.parse_args()
    n = 300 if args.quick else args.ticks
    load_before = os.getloadavg()[0]
    parts = tick_parts(n)
    floor = floor_us_per_tick(1.0 if args.quick else 60.0)
    puts = {str(k): put_floor(min(n, 5000), k) for k in (0, 1, 2)}
    result: dict[str, Any] = {
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "ticks": n,
        "quick": args.quick,
        "load_before": load_before,
        "load_after": os.getloadavg()[0],
        "tick_parts_us": parts,
        "floor_us_per_tick": floor,
        "work_vs_floor": parts["work"]["p50_us"] / floor,
        "put_us": puts,
    }
    print(f"{'part of the tick':24s} {'p50 µs':>9s} {'p99 µs':>9s}")
    for part, v in parts.items():
        print(f"{part:24s} {v['p50_us']:9.2f} {v['p99_us']:9.2f}")
    print(f"{'floor: the law, compiled':24s} {floor:9.3f}")
    print(f"work / floor (p50): {result['work_vs_floor']:.0f}x")
    for k, v in puts.items():
        print(f"{'put, ' + k + ' subscriber(s)':24s} {v['p50_us']:9.2f} {v['p99_us']:9.2f}")
    print(f"load average before {load_before:.2f}, after {result['load_after']:.2f}")
    out = args.out or (None if args.quick else REPO / "bench" / "results" / "tick.json")
    if out is not None:
        out.write_text(json.dumps(result, indent=2) + "\n")
        print(f"results: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
