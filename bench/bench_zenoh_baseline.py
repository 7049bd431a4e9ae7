"""Baseline for the live rig's latency: bare Zenoh, Python, through one relay process.

    python bench/bench_zenoh_baseline.py [--rate-hz 1000] [--duration 20] [--out result.json]

Three processes on 127.0.0.1, peers with explicit endpoints (the rig's topology, no router in the
path): ``ping`` publishes a wave-packet-sized payload stamped with its wall clock (the same 8-byte
attachment the rig uses) at ``--rate-hz``; ``relay`` forwards every sample from its callback (what the
rig's relay does, minus the loss stage); ``pong`` stamps the arrival (one way: ping → relay → pong, from
timestamps on one host clock) and echoes it back through the relay, and ``ping`` measures the round trip.
The rig's one-way latency divided by this one is the stack's overhead.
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
PAYLOAD = b'{"seq":%d,"t":%.3f,"wave":[0.12345678901234567]}'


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


def relay(args: argparse.Namespace) -> int:
    stop = _stop_flag()
    s = _session([args.listen], [])
    try:
        pubs = {"ping": _pub(s, f"{args.prefix}/ping_out"), "pong": _pub(s, f"{args.prefix}/pong_out")}

        def forward(name: str) -> Any:
            pub = pubs[name]

            def cb(sample: zenoh.Sample) -> None:
                pub.put(sample.payload, attachment=sample.attachment)  # forward as is: the origin's stamp

            return cb

        subs = [s.declare_subscriber(f"{args.prefix}/{n}", forward(n)) for n in pubs]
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
    try:
        pub = _pub(s, f"{args.prefix}/pong")

        def cb(sample: zenoh.Sample) -> None:
            now = time.time_ns()
            att = sample.attachment
            origin = STAMP.unpack(att.to_bytes())[0] if att is not None else now
            one_way.append(now - origin)
            pub.put(sample.payload, attachment=STAMP.pack(origin))

        sub = s.declare_subscriber(f"{args.prefix}/ping_out", cb)
        while not stop[0]:
            time.sleep(0.1)
        sub.undeclare()
    finally:
        s.close()
    Path(args.out).write_text(json.dumps({"one_way_ns": one_way}))
    return 0


def ping(args: argparse.Namespace, relay_ep: str) -> dict[str, Any]:
    s = _session([f"tcp/127.0.0.1:{_free_port()}"], [relay_ep])
    rtt: list[int] = []
    try:
        pub = _pub(s, f"{args.prefix}/ping")

        def cb(sample: zenoh.Sample) -> None:
            now = time.time_ns()
            att = sample.attachment
            if att is not None:
                rtt.append(now - STAMP.unpack(att.to_bytes())[0])

        sub = s.declare_subscriber(f"{args.prefix}/pong_out", cb)
        time.sleep(1.0)  # let the links come up
        period = 1.0 / args.rate_hz
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < args.duration:
            pub.put(PAYLOAD % (k, k * period), attachment=STAMP.pack(time.time_ns()))
            k += 1
            delay = t0 + k * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        time.sleep(0.5)
        sub.undeclare()
    finally:
        s.close()
    return {"sent": k, "rtt_ns": rtt}


def _free_port() -> int:
    from shared.bus import free_port

    return free_port()


def _pct(a: list[int] | np.ndarray, q: float) -> float:
    return float(np.percentile(np.asarray(a), q)) / 1000.0 if len(a) else float("nan")


def run_all(args: argparse.Namespace) -> dict[str, Any]:
    relay_ep = f"tcp/127.0.0.1:{_free_port()}"
    pong_ep = f"tcp/127.0.0.1:{_free_port()}"
    out = Path(args.out or "baseline.json").with_suffix(".pong.json")
    me = [sys.executable, os.path.abspath(__file__), "--prefix", args.prefix]
    procs = [subprocess.Popen([*me, "--role", "relay", "--listen", relay_ep], start_new_session=True)]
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
    one_way = json.loads(out.read_text())["one_way_ns"]
    out.unlink()
    rtt = res["rtt_ns"]
    return {
        "what": "bare zenoh-python, ping -> relay process -> pong on 127.0.0.1 (peers, explicit endpoints)",
        "rate_hz": args.rate_hz,
        "duration_s": args.duration,
        "sent": res["sent"],
        "received": len(one_way),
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
    args = p.parse_args(argv)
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
