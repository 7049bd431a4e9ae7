"""Replay a ``teleop sim`` MCAP log onto Zenoh at real time: a stand-in rig for dashboard work.

    python -m teleop.dashboard.dev_replay run.mcap --rig demo --listen tcp/127.0.0.1:7447 [--loop]

Publishes every logged topic under ``teleop/<rig>/...`` at its rig time, plus what a live rig adds:
``epoch`` (1 Hz), ``channel/settings`` (1 Hz, from the logged stats) and the liveliness tokens
``alive/master``, ``alive/slave``, ``alive/channel``. It ignores ``channel/set`` and ``operator``:
a replay cannot react, so use the real rig to test controls.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from teleop.shared.core.config import LossCfg
from teleop.shared.core.messages import ChannelSettings, Epoch, LossSettings, encode
from teleop.shared.runtime.pubsub import Publisher
from teleop.shared.runtime.session import BusSettings, add_zenoh_arguments, open_session

SKIP = ("master/wave", "slave/wave")  # nothing on the dashboard uses them; halves the traffic


def _sigterm(_sig: int, _frame: Any) -> None:
    sys.exit(0)


def replay_once(session: Any, path: Path, rig: str, speed: float, stop_after_s: float | None) -> None:
    pubs: dict[str, Any] = {}
    epoch_ns = time.time_ns()
    t_wall0 = time.perf_counter()
    next_meta = 0.0
    last_stats: dict[str, Any] = {}
    t0_ns: int | None = None  # the log's first log_time: a sim log's is its start, rig t = 0 (docs/foxglove.md)
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _schema, channel, message in reader.iter_messages(log_time_order=True):
            if channel.topic.startswith("/foxglove/"):  # derived for Foxglove, not on the bus
                continue
            name = channel.topic.split("/", 2)[2]
            if name in SKIP:
                continue
            t0_ns = message.log_time if t0_ns is None else t0_ns
            t_rig = (message.log_time - t0_ns) / 1e9
            if stop_after_s is not None and t_rig > stop_after_s:
                return
            wait = t_rig / speed - (time.perf_counter() - t_wall0)
            if wait > 0.002:
                time.sleep(wait)
            if t_rig >= next_meta:
                next_meta = t_rig + 1.0
                session.put(
                    f"teleop/{rig}/epoch",
                    encode(Epoch(epoch_ns, rate_hz=_shape(path)[1], n_joints=_shape(path)[0])),
                )
                if last_stats:
                    # The stats carry the loss model's main keys; the others are the defaults.
                    loss = {k: last_stats[k] for k in ("model", "apply", "rate", "period_s") if k in last_stats}
                    settings = ChannelSettings(
                        t=t_rig,
                        ok=True,
                        error="",
                        id="",
                        loss=LossSettings(**(asdict(LossCfg()) | loss)),
                        delay_s=last_stats.get("delay_s", 0.0),
                        jitter_s=0.0,
                    )
                    session.put(f"teleop/{rig}/channel/settings", encode(settings))
            if name == "channel/stats":
                last_stats = json.loads(message.data)
            pub = pubs.get(name)
            if pub is None:
                pub = pubs[name] = Publisher(session, f"teleop/{rig}/{name}")
            pub.put(message.data)


_shape_cache: dict[Path, tuple[int, float]] = {}


def _shape(path: Path) -> tuple[int, float]:
    """(joints, rate in Hz) of the rig in the log, from its first states: len(q), and 1 / the spacing
    of one site's consecutive ``t`` (a log of a 250 Hz run announced as 1 kHz drew a wrong ghost)."""
    if path not in _shape_cache:
        n = 1
        t_by_topic: dict[str, float] = {}
        with open(path, "rb") as f:
            for _s, c, m in make_reader(f).iter_messages(topics=None):
                d = json.loads(m.data)
                if not (isinstance(d, dict) and "q" in d and isinstance(d.get("t"), int | float)):
                    continue
                n = len(d["q"])
                if c.topic in t_by_topic and d["t"] > t_by_topic[c.topic]:
                    _shape_cache[path] = (n, round(1.0 / (d["t"] - t_by_topic[c.topic]), 6))
                    break
                t_by_topic[c.topic] = d["t"]
            else:
                _shape_cache[path] = (n, 1000.0)
    return _shape_cache[path]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m teleop.dashboard.dev_replay", description=__doc__.split("\n\n")[0])
    p.add_argument("log", type=Path, help="MCAP log written by `teleop sim ... --log`")
    p.add_argument("--loop", action="store_true", help="start again at the end (a new epoch each time)")
    p.add_argument("--speed", type=float, default=1.0, help="replay speed factor (default 1)")
    p.add_argument("--stop-after", type=float, metavar="S", help="stop each pass at this rig time")
    add_zenoh_arguments(p)
    args = p.parse_args(argv)
    signal.signal(signal.SIGTERM, _sigterm)
    session = open_session(BusSettings.of(args))
    tokens = [
        session.liveliness().declare_token(f"teleop/{args.rig}/alive/{role}") for role in ("master", "slave", "channel")
    ]
    try:
        while True:
            replay_once(session, args.log, args.rig, args.speed, args.stop_after)
            if not args.loop:
                break
    except KeyboardInterrupt:
        pass
    finally:
        for tok in tokens:
            tok.undeclare()
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
