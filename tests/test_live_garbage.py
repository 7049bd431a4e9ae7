"""Garbage on every key the live processes subscribe to: counted, dropped, no crash, the loop keeps its
rate and the trajectories are the simulator's; then every process exits 0 on SIGINT or SIGTERM."""

from __future__ import annotations

import json
import signal
import struct
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from tests.live_util import (
    alive_roles,
    assert_agrees,
    endpoint,
    events,
    mesh,
    payloads,
    read_log,
    rig,
    rig_name,
    seq_gaps,
    sim_agreement,
    wait_until,
)

pytestmark = [pytest.mark.live, pytest.mark.rig]

RATE_HZ = 500
BIG = b"1" + b"0" * 400  # a JSON integer no float holds: float() of it raises OverflowError
DEEP = b"[" * 2000 + b"]" * 2000  # nested past the JSON parsers' limit: RecursionError, not DecodeError

WAVE_GARBAGE = [
    b"\xff\xfe\x00 not json",
    b"",
    b'{"seq": 12, "t": 0.024, "wa',  # truncated
    b'{"seq": 12, "t": 0.024, "wave": [NaN]}',
    b'{"seq": 12, "t": 0.024, "wave": [1e999]}',  # inf
    b'{"seq": "12", "t": 0.024, "wave": [0.1]}',  # wrong type
    b'{"seq": 12, "t": 0.024, "wave": [0.1, 0.2]}',  # wrong length
    b'{"seq": 12, "t": 5.0, "wave": [0.1]}',  # t does not match seq
    b'{"seq": 900000000, "t": 1800000.0, "wave": [0.1]}',  # far in the future
    b'{"seq": -3, "t": -0.006, "wave": [0.1]}',
    b'{"seq": 0, "t": 0.0, "wave": [0.0]}',  # valid but stale (the sites) or late (the relay: made long ago)
    b'{"seq": %s, "t": 0.0, "wave": [0.1]}' % BIG,
    b'{"seq": 12, "t": %s, "wave": [%s]}' % (BIG, BIG),
    b"[1, 2, 3]",
    b'"a string"',
    DEEP,
    b'{"seq": 12, "t": 0.024, "wave": [0.1], "x": %s}' % DEEP,
]
# The send stamp in the attachment (the recorder's publish_time, the relay's origin stamp), garbled:
# none, a stamp before 1970 (once a struct.error that killed the recorder and corrupted its chunk),
# two stamps with a negative origin, the wrong size, the largest int64.
ATTACHMENTS = [None, struct.pack("<q", -5), struct.pack("<qq", 5, -1), b"abc", struct.pack("<q", (1 << 63) - 1)]
OTHER_GARBAGE = {
    "operator": [
        b"nope",
        b'{"kind": "explode"}',
        b'{"kind": "pulse", "amplitude": [1e999], "width_s": 1}',
        b'{"kind": "pulse", "amplitude": [1, 2, 3]}',
        b'{"kind": "handle", "active": "yes"}',
        b'{"kind": "pulse", "width_s": %s}' % BIG,
        b'{"kind": "pulse", "amplitude": [%s]}' % BIG,
        b'{"kind": "handle", "target": -%s}' % BIG,
        b"[]",
        DEEP,
        b'{"kind": "reset", "x": %s}' % DEEP,
    ],
    "channel/set": [
        b"{",
        b'{"rate": 5}',
        b'{"model": "nonsense"}',
        b'{"delay_s": -1}',
        b'{"bogus": 1}',
        b"7",
        b'{"terms": 2.5}',
        b'{"rate": %s}' % BIG,
        b'{"terms": %s, "delay_s": %s}' % (BIG, BIG),
        DEEP,
        b'{"id": %s, "rate": 0.02}' % DEEP,
    ],
    "epoch": [
        b"garbage",
        b'{"epoch_ns": "soon"}',
        b'{"epoch_ns": 5, "rate_hz": 0, "n_joints": 1}',
        b'{"epoch_ns": 5, "rate_hz": 1000, "n_joints": 9}',
        b'{"epoch_ns": 5, "rate_hz": %s, "n_joints": 1}' % BIG,
        b'{"epoch_ns": %s, "rate_hz": 1000, "n_joints": %s}' % (BIG, BIG),
        DEEP,
    ],
}


def test_garbage_everywhere_then_signals(tmp_path: Path) -> None:
    name = rig_name("g")
    router = endpoint()
    ep = {k: endpoint() for k in ("channel", "slave", "master", "recorder")}
    log_path = tmp_path / "g.mcap"
    sets = [f"--set=run.rate_hz={RATE_HZ}"]
    with rig(tmp_path) as r:
        router_p = r.start("router", "router", "--listen", router)
        rec = r.start("recorder", "record", "--log", str(log_path), "--rig", name, *mesh(ep, "recorder", router))
        chan = r.start("channel", "channel", "paper_loss2", *sets, "--rig", name, *mesh(ep, "channel", router))
        slave = r.start("slave", "slave", "paper_loss2", *sets, "--rig", name, *mesh(ep, "slave", router))
        lonely = r.start("lonely", "slave", "paper_loss2", "--rig", rig_name("nobody"), "--connect", router)
        up = [router_p, rec, chan, slave]
        wait_until(lambda: {"recorder", "channel", "slave"} <= alive_roles(router, name), 90, "rig up", 0.5, up)
        master = r.start("master", "master", "paper_loss2", *sets, "--rig", name, *mesh(ep, "master", router))
        ticking = lambda: "started" in master.stderr() and "started" in slave.stderr()  # noqa: E731
        wait_until(ticking, 90, "ticking", watch=[*up, master])
        time.sleep(1.0)

        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("connect/endpoints", json.dumps([router, ep["channel"], ep["slave"], ep["master"]]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        keys = {
            k: f"teleop/{name}/{k}"
            for k in ("master/wave", "slave/wave", "channel/to_slave", "channel/to_master", *OTHER_GARBAGE)
        }
        replies = []
        with zenoh.open(conf) as z:
            time.sleep(0.5)
            t_end = time.monotonic() + 3.0
            i = 0
            while time.monotonic() < t_end:
                for short, key in keys.items():
                    pool = OTHER_GARBAGE.get(short, WAVE_GARBAGE)
                    z.put(key, pool[i % len(pool)], attachment=ATTACHMENTS[i % len(ATTACHMENTS)])
                if i % 50 == 0:  # the queryable side of channel/set too
                    pool = OTHER_GARBAGE["channel/set"]
                    replies += [
                        rep.ok.payload.to_bytes()
                        for rep in z.get(keys["channel/set"], payload=pool[i % len(pool)], timeout=2.0)
                        if rep.ok
                    ]
                i += 1
                time.sleep(0.005)
        time.sleep(1.0)
        assert all(p.alive() for p in (chan, slave, master, rec, router_p, lonely)), r.stderr()
        rcs = {
            "master": master.stop(signal.SIGINT),
            "slave": slave.stop(signal.SIGTERM),
            "channel": chan.stop(signal.SIGINT),
            "lonely": lonely.stop(signal.SIGTERM),
            "recorder": rec.stop(signal.SIGTERM),
            "router": router_p.stop(signal.SIGINT),
        }
        assert all(rc == 0 for rc in rcs.values()), (rcs, r.stderr())
        assert "waiting for master" in lonely.stderr() or "ready" in lonely.stderr()

    assert replies and all(json.loads(b)["ok"] is False for b in replies)
    log = read_log(log_path)
    stopped = {e["source"]: e["detail"] for e in events(log, name, event="stopped")}
    assert stopped["master"]["rx"]["bad"] > 10 and stopped["slave"]["rx"]["bad"] > 10, stopped
    assert stopped["master"]["rx"]["stale"] > 0 and stopped["slave"]["rx"]["stale"] > 0, stopped
    assert stopped["channel"]["bad"] > 10 and stopped["channel"]["late"] > 0, stopped
    assert stopped["master"]["bad_operator"] > 3 and stopped["slave"]["bad_epoch"] > 3, stopped
    for source in ("master", "slave", "channel"):
        assert events(log, name, source, "bad packets"), source
    assert events(log, name, "channel", "settings rejected")[-1]["detail"]["count"] > 3
    assert not events(log, name, "channel", "settings changed")
    assert payloads(log, f"teleop/{name}/channel/settings")[-1]["loss"]["model"] == "pulse"
    assert events(log, name, "recorder", "bad payloads")
    # The loops kept their rate (no tick skipped, none lost) and nothing got through: the trajectories
    # are still the simulator's.
    for site in ("master", "slave"):
        st = payloads(log, f"teleop/{name}/{site}/state")
        assert seq_gaps(st) == 0 and stopped[site]["skipped"] == 0, site
        gone = np.array([m["peer"] == "gone" for m in st[: -RATE_HZ // 10]])
        assert gone.mean() < 0.05, site  # (a loaded machine can stall a packet past the watchdog)
    agreement = sim_agreement(log, name, [f"run.rate_hz={RATE_HZ}"], 20.0)
    print("garbage run vs sim:", agreement)
    assert_agrees(agreement)
