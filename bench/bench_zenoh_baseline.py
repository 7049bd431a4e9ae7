"""Baseline for the live rig's latency: bare Zenoh, Python, through one relay process.

    python bench/bench_zenoh_baseline.py [--rate-hz 1000] [--duration 20] [--out result.json]

Three processes on 127.0.0.1, peers with explicit endpoints (the rig's topology, no router in the
path): ``ping`` publishes a wave-packet-sized payload stamped with its wall clock (the same 8-byte
attachment the rig uses) at ``--rate-hz``; ``relay`` forwards every sample from its callback (what the
rig's relay does, minus the loss stage); ``pong`` stamps the arrival (one way: ping → relay → pong, from
timestamps on one host clock) and echoes it back through the relay, and ``ping`` measures the round trip.
The rig's one-way latency divided by this one is the stack's overhead.

Options for taking the rig's latency apart (docs/live.md, "Measured"): ``--work core`` runs
the rig relay's own per-packet path in the relay; ``--rt-priority N`` runs all three SCHED_FIFO, as the
rig's sites and relay; ``--transport unix`` uses Unix sockets instead of TCP, ``udp`` UDP; ``--align-epoch-ns E
--align-offset-us O`` sends packet k at E + k/rate + O, i.e. in phase with a running rig's master
(``bench_rig.py --baseline concurrent``), so both compete for the cores at the same moments.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

STAMP = struct.Struct("<q")
PAYLOAD = b'{"seq":%d,"t":%a,"wave":[0.12345678901234567]}'


def _session(listen: list[str], connect: list[str]) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    return zenoh.open(conf)


EXPRESS = os.environ.get("BASELINE_EXPRESS", "1") == "1"


def _pub(s: zenoh.Session, key: str) -> zenoh.Publisher:
    return s.declare_publisher(
        key, congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.REAL_TIME, express=EXPRESS
    )


def _stop_flag() -> list[bool]:
    flag = [False]

    def handler(signum: int, frame: Any) -> None:
        flag[0] = True

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return flag


def _origin_ns(att: zenoh.ZBytes | None) -> int | None:
    """The origin's send stamp: the only one (a bare stamp here), or, from the rig's relay, the
    origin stamp it forwards (teleop.shared.runtime.bus: the attachment's format)."""
    if att is None:
        return None
    b = att.to_bytes()
    if len(b) == STAMP.size:
        return int(STAMP.unpack(b)[0])
    from teleop.shared.runtime.stamps import origin_time_ns

    return origin_time_ns(b) or None


def relay(args: argparse.Namespace) -> int:
    """Forward ``ping`` → ``ping_out`` and ``pong`` → ``pong_out``. ``--work none``: the payload as is;
    ``--work core``: through the rig relay's own per-packet path (``teleop.channel.relay.RelayCore.receive``
    with the paper_loss2 channel, under a lock, and ``teleop.shared.runtime.pubsub.Publisher`` with its two stamps), so
    the difference between the two is what the relay's Python costs per packet."""
    stop = _stop_flag()
    s = _session([args.listen], [])
    try:
        names = ("ping", "pong")
        if args.work == "none":
            pubs = {n: _pub(s, f"{args.prefix}/{n}_out") for n in names}

            def forward(name: str) -> Any:
                pub = pubs[name]

                def cb(sample: zenoh.Sample) -> None:
                    pub.put(sample.payload, attachment=sample.attachment)  # as is: the origin's stamp

                return cb
        else:
            import threading

            from teleop.channel.relay import RelayCore
            from teleop.scenarios import path as scenario_path
            from teleop.shared.core.config import load_scenario
            from teleop.shared.runtime.pubsub import Publisher
            from teleop.shared.runtime.stamps import send_time_ns

            sc = load_scenario(scenario_path("paper_loss2"))
            core = RelayCore(sc.channel, sc.run.seed, args.rate_hz, 1)
            lock = threading.Lock()
            outs = {d: Publisher(s, f"{args.prefix}/{n}_out", realtime=True) for d, n in enumerate(names)}

            def forward(name: str) -> Any:
                direction = names.index(name)

                def cb(sample: zenoh.Sample) -> None:
                    data = sample.payload.to_bytes()
                    origin = send_time_ns(sample.attachment) or 0
                    seq = int(data[7 : data.index(b",")])  # the rig clock: the packet's own tick
                    with lock:
                        for d, payload, t0 in core.receive(direction, data, seq, origin):
                            outs[d].put(payload, t0 or None)
                        if seq % 100 == 0:
                            core.prefetch()  # as the rig relay's tick does, off the packet's path

                return cb

        subs = [s.declare_subscriber(f"{args.prefix}/{n}", forward(n)) for n in names]
        while not stop[0]:
            time.sleep(0.1)
        for sub in subs:
            sub.undeclare()
        return 0
    finally:
        s.close()


def pong(args: argparse.Namespace) -> int:
    stop = _stop_flag()
    s = _session([args.listen], [args.relay])
    one_way: list[int] = []
    with_level = [0]  # packets that came through the rig relay's path (they carry its L)
    try:
        pub = _pub(s, f"{args.prefix}/pong")

        def cb(sample: zenoh.Sample) -> None:
            now = time.time_ns()
            origin = _origin_ns(sample.attachment) or now
            one_way.append(now - origin)
            pub.put(sample.payload, attachment=STAMP.pack(origin))
            with_level[0] += b'"L":' in sample.payload.to_bytes()  # after the stamp and the echo

        sub = s.declare_subscriber(f"{args.prefix}/ping_out", cb)
        while not stop[0]:
            time.sleep(0.1)
        sub.undeclare()
    finally:
        s.close()
    Path(args.out).write_text(json.dumps({"one_way_ns": one_way, "with_level": with_level[0]}))
    return 0


def ping(args: argparse.Namespace, relay_ep: str) -> dict[str, Any]:
    s = _session([_endpoint(args, "ping")], [relay_ep])
    rtt: list[int] = []
    try:
        pub = _pub(s, f"{args.prefix}/ping")

        def cb(sample: zenoh.Sample) -> None:
            now = time.time_ns()
            origin = _origin_ns(sample.attachment)
            if origin is not None:
                rtt.append(now - origin)

        sub = s.declare_subscriber(f"{args.prefix}/pong_out", cb)
        time.sleep(1.0)  # let the links come up
        period = 1.0 / args.rate_hz
        k = 0
        if args.align_epoch_ns:
            # In phase with a running rig: packet k leaves when the rig's master puts its wave k.
            from teleop.shared.runtime.ticker import Ticker

            ticker = Ticker(args.align_epoch_ns, args.rate_hz, spin_us=50.0)
            k0 = k = max(0, ticker.current_tick() + 2)
            phase = args.align_offset_us * 1e-6 * args.rate_hz
            while k - k0 < args.duration * args.rate_hz:
                ticker.wait(k, phase=phase)
                pub.put(PAYLOAD % (k, k * (1.0 / args.rate_hz)), attachment=STAMP.pack(time.time_ns()))
                k += 1
            k -= k0
        else:
            t0 = time.monotonic()
            while time.monotonic() - t0 < args.duration:
                pub.put(PAYLOAD % (k, k * (1.0 / args.rate_hz)), attachment=STAMP.pack(time.time_ns()))
                k += 1
                delay = t0 + k * period - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
        time.sleep(0.5)
        sub.undeclare()
    finally:
        s.close()
    return {"sent": k, "rtt_ns": rtt}


def _endpoint(args: argparse.Namespace, role: str) -> str:
    if args.transport == "unix":
        return f"unixsock-stream//tmp/teleop-baseline-{os.getpid()}-{role}.sock"
    return f"{args.transport}/127.0.0.1:{_free_port()}"


def _free_port() -> int:
    from teleop.shared.runtime.ports import free_port

    return free_port()


def _pct(a: list[int] | np.ndarray, q: float) -> float:
    return float(np.percentile(np.asarray(a), q)) / 1000.0 if len(a) else float("nan")


def run_all(args: argparse.Namespace) -> dict[str, Any]:
    relay_ep = _endpoint(args, "relay")
    pong_ep = _endpoint(args, "pong")
    out = Path(args.out or "baseline.json").with_suffix(".pong.json")
    me = [sys.executable, os.path.abspath(__file__), "--prefix", args.prefix, "--rt-priority", str(args.rt_priority)]
    me += ["--rate-hz", str(args.rate_hz), "--transport", args.transport]
    relay_argv = [*me, "--role", "relay", "--listen", relay_ep, "--work", args.work]
    procs = [subprocess.Popen(relay_argv, start_new_session=True)]
    time.sleep(0.5)
    procs.append(
        subprocess.Popen(
            [*me, "--role", "pong", "--listen", pong_ep, "--relay", relay_ep, "--out", str(out)], start_new_session=True
        )
    )
    try:
        time.sleep(1.0)
        res = ping(args, relay_ep)
    finally:
        for p in reversed(procs):
            p.send_signal(signal.SIGINT)
        for p in procs:
            p.wait(30)
    got = json.loads(out.read_text())
    one_way = got["one_way_ns"]
    out.unlink()
    rtt = res["rtt_ns"]
    return {
        "what": "bare zenoh-python, ping -> relay process -> pong on 127.0.0.1 (peers, explicit endpoints)",
        "rate_hz": args.rate_hz,
        "duration_s": args.duration,
        "relay_work": args.work,
        "transport": args.transport,
        "rt_priority": args.rt_priority,
        "in_phase_with_epoch_ns": args.align_epoch_ns or None,
        "sent": res["sent"],
        "received": len(one_way),
        "received_with_level": got["with_level"],
        "one_way_p50_us": _pct(one_way, 50),
        "one_way_p99_us": _pct(one_way, 99),
        "half_rtt_p50_us": _pct(rtt, 50) / 2,
        "half_rtt_p99_us": _pct(rtt, 99) / 2,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--role", choices=("all", "relay", "pong"), default="all")
    p.add_argument("--rate-hz", type=float, default=1000.0)
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--prefix", default=f"bench/baseline/{os.getpid()}")
    p.add_argument("--listen", default="")
    p.add_argument("--relay", default="")
    p.add_argument("--out", default="")
    p.add_argument(
        "--work", choices=("none", "core"), default="none", help="relay: forward as is, or the rig relay's path"
    )
    p.add_argument("--rt-priority", type=int, default=0, help="SCHED_FIFO priority of all three (0: normal)")
    p.add_argument(
        "--transport", choices=("tcp", "udp", "unix"), default="tcp", help="TCP or UDP on 127.0.0.1, or Unix sockets"
    )
    p.add_argument("--align-epoch-ns", type=int, default=0, help="ping in phase with a rig of this epoch")
    p.add_argument("--align-offset-us", type=float, default=0.0, help="... this long after each of its ticks")
    args = p.parse_args(argv)
    if args.rt_priority:  # the children inherit it and set it again
        from teleop.shared.runtime.ticker import set_realtime

        set_realtime(args.rt_priority)
    if args.role == "relay":
        return relay(args)
    if args.role == "pong":
        return pong(args)
    res = run_all(args)
    text = json.dumps(res, indent=2)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
