"""The recorder's cheap path for the 1 kHz topics (recorder/node.py, ``Recorder.write``) keeps what
the full decode decided: a real MCAP file written by ``Recorder.write`` from a rig's messages with
hostile ones mixed in, read back.

- A payload is written exactly when it is one JSON object (msgspec's untyped decoder): invalid UTF-8
  or an out-of-range number in any field of a wave or a state is counted ``bad`` and not written,
  an extra field is written.
- Each message's log time is :meth:`Recorder.log_time_ns` of its decoded dict; the tick topics' last
  seq counts integers only; every arrival's counter counts, a bad payload's too (a gap of two puts
  is two lost).
- The Foxglove topics in the file are what :class:`teleop.shared.log.foxglove.LiveDeriver` derives from every
  written message's dict (``take``), whatever the recorder skipped decoding.
"""

from __future__ import annotations

import math
import struct
import time
from pathlib import Path
from typing import Any

import msgspec
from mcap.reader import make_reader

from teleop.recorder.node import Recorder, short_topic
from teleop.shared.log import foxglove as fx
from teleop.shared.runtime.stamps import COUNTER_MAGIC, put_counter

RIG = "fp"
_ATT = struct.Struct("<q4sQQ")  # shared/runtime/bus.py's attachment: send stamp + counter


def _rig_payloads(epoch_ns: int, ticks: list[int]) -> list[tuple[str, bytes]]:
    """(key, payload) of a 1-DOF rig at 1 kHz over these ticks with hostile payloads on its 1 kHz
    topics."""
    enc = msgspec.json.encode
    out: list[tuple[str, bytes]] = [("epoch", enc({"epoch_ns": epoch_ns, "rate_hz": 1000.0, "n_joints": 1}))]
    for k in ticks:
        t = k / 1000
        q_m, q_s = 0.3 * math.sin(3.0 * t), 0.3 * math.sin(3.0 * (t - 0.004))
        out.append(("master/wave", enc({"seq": k, "t": t, "wave": [0.7 * q_m]})))
        out.append(("slave/wave", enc({"seq": k, "t": t, "wave": [-0.7 * q_s]})))
        out.append(("channel/to_slave", enc({"seq": k, "t": t, "wave": [0.7 * q_m], "L": 1.0})))
        out.append(("channel/to_master", enc({"seq": k, "t": t, "wave": [-0.7 * q_s], "L": 1.0})))
        for site, q in (("master", q_m), ("slave", q_s)):
            state = {"seq": k, "t": t, "q": [q], "qd": [0.1], "r": [q], "tau": [0.0], "f_ext": [0.0], "x": [q],
                     "stored": 0.0, "late_us": 10.0, "rx_age_us": 1000.0, "rx_seq": k - 1, "peer": "ok"}  # fmt: skip
            out.append((f"{site}/state", enc(state)))
        if k % 10 == 0:
            out.append(("channel/stats", enc({"t": t, "L": 1.0 if k % 200 < 100 else 0.0, "delivered": k})))
        if k % 97 == 5:  # hostile ones, each after a valid message of its topic
            out += [
                ("master/state", b'{"seq":%d,"t":%r,"q":[0.1],"peer":"\xff"}' % (k, t)),  # invalid UTF-8
                ("slave/state", b'{"seq":%d,"t":%r,"q":[0.1],"qd":[1e999]}' % (k, t)),  # out of range
                ("master/wave", b'{"seq":%d,"t":%r,"wave":[0.1],"x":"\xed\xa0\x80"}' % (k, t)),  # surrogate
                ("channel/to_slave", b'{"seq":%d,"t":%r,"wave":[0.1],"x":1e400}' % (k + 1, t)),
                ("slave/wave", b"[1, 2]"),
                ("slave/wave", b'{"seq":1, "t":'),
            ]
        if k % 89 == 7:  # odd but valid JSON objects: written, as the full decode takes them
            out += [
                ("master/state", enc({"seq": True, "t": "soon", "q": "x"})),
                ("slave/state", enc({"seq": 9.5, "t": t, "q": [0.2, 0.3], "extra": {"a": [1, 2]}})),
                ("channel/to_slave", enc({"seq": k, "t": t + 0.0005, "wave": [0.05], "L": 1.0, "note": "ü"})),
                ("master/wave", enc({"t": 1e300, "wave": []})),
                ("channel/to_master", enc({"seq": k, "t": None})),
            ]
    out.append(("slave/wave", enc({"seq": 10**30, "t": 0.0, "wave": [0.0]})))  # an integer far ahead
    out.append(("master/wave", enc({"seq": False, "t": 0.0, "wave": [0.0]})))  # not a tick number
    return out


def _json_object(data: bytes) -> dict[str, Any] | None:
    try:
        obj = msgspec.json.decode(data)
    except (msgspec.DecodeError, RecursionError):
        return None
    return obj if isinstance(obj, dict) else None


def test_cheap_path_keeps_what_the_full_decode_decided(tmp_path: Path) -> None:
    epoch_ns = time.time_ns() - 2_000_000_000
    ticks = [*range(1300), *range(300)]  # then rig time goes back: a new run, the ghost starts again
    sent = _rig_payloads(epoch_ns, ticks)
    rec = Recorder(tmp_path / "fp.mcap")
    counters: dict[str, int] = {}
    pub_ids = {name: i + 1 for i, name in enumerate(dict.fromkeys(name for name, _ in sent))}
    expected: list[tuple[str, bytes, int]] = []  # (key, payload, log time) of what must be written
    ref = fx.LiveDeriver()  # fed the full dicts: what the Foxglove topics must hold
    expected_fox: list[tuple[str, int, dict[str, Any]]] = []
    bad = 0
    for i, (name, data) in enumerate(sent):
        key = f"teleop/{RIG}/{name}"
        n = counters.get(name, 0)
        if name == "slave/state" and n == 500:  # two puts of this publisher never arrive
            n += 2
        counters[name] = n + 1
        att = _ATT.pack(epoch_ns + i * 100_000, COUNTER_MAGIC, pub_ids[name], n)
        assert put_counter(att) is not None
        received_ns = epoch_ns + 2_000_000_000 + i * 100_000
        ok = rec.write(key, received_ns, data, att)
        obj = _json_object(data)
        assert ok == (obj is not None), (name, data)
        if obj is None:
            bad += 1
            continue
        stamp = rec.log_time_ns(obj, received_ns)
        expected.append((key, data, stamp))
        for topic, msg in ref.take(short_topic(key), obj, stamp):
            expected_fox.append((topic, stamp, msgspec.json.decode(msgspec.json.encode(msg))))
    rec.close()
    assert sum(rec.bad.values()) == bad == 6 * len([k for k in ticks if k % 97 == 5])
    assert rec.loss.by_topic() == {"slave/state": 2}  # the bad ones arrived: their counters count

    written: list[tuple[str, bytes, int]] = []
    fox: list[tuple[str, int, dict[str, Any]]] = []
    with open(tmp_path / "fp.mcap", "rb") as f:
        for _s, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if channel.topic.startswith("/foxglove/"):
                fox.append((channel.topic, message.log_time, msgspec.json.decode(message.data)))
            else:
                written.append((channel.topic, bytes(message.data), message.log_time))
    assert written == expected
    assert len(fox) > 3 * 15 and fox == expected_fox  # scenes, transforms, tracking: some every 25 ms
    # the last integer seq per tick topic; the odd ones (True, 9.5) never count, nor False
    assert rec.last_tick[f"teleop/{RIG}/master/state"][0] == 1299
    assert rec.last_tick[f"teleop/{RIG}/slave/state"][0] == 1299
    assert rec.last_tick[f"teleop/{RIG}/master/wave"][0] == 1299
    assert rec.last_tick[f"teleop/{RIG}/slave/wave"][0] == 10**30


def test_a_site_stopping_counts_the_missing_states_at_their_rate(tmp_path: Path) -> None:
    """At 4 kHz with ``live.state_hz`` 1000 a site puts its state every 4th tick: after its
    ``stopped`` event the recorder counts as lost exactly the waves and the states it put and the
    recorder never got (here the last 10 ticks), not the ticks that had no state."""
    enc = msgspec.json.encode
    epoch_ns = time.time_ns() - 5_000_000_000
    rec = Recorder(tmp_path / "st.mcap")
    n_ticks, every, withheld = 4000, 4, 10
    rec.write(f"teleop/{RIG}/epoch", epoch_ns, enc({"epoch_ns": epoch_ns, "rate_hz": 4000.0, "n_joints": 1}), None)
    for k in range(n_ticks - withheld):
        t = k / 4000
        rec.write(f"teleop/{RIG}/master/wave", epoch_ns, enc({"seq": k, "t": t, "wave": [0.1]}), None)
        if k % every == 0:
            state = {"seq": k, "t": t, "q": [0.1], "qd": [0.0], "r": [0.1], "tau": [0.0], "f_ext": [0.0], "x": [0.1],
                     "stored": 0.0, "late_us": 1.0, "rx_age_us": 250.0, "rx_seq": k - 1, "peer": "ok"}  # fmt: skip
            rec.write(f"teleop/{RIG}/master/state", epoch_ns, enc(state), None)
    stopped = {"t": n_ticks / 4000, "source": "master", "event": "stopped", "detail": {"ticks": n_ticks}}
    rec.write(f"teleop/{RIG}/events", epoch_ns, enc(stopped), None)
    rec.tail(time.time_ns())
    rec.close()
    # ticks 3990..3999 never arrived: 10 waves; states were due at 3992 and 3996
    assert rec.loss.by_topic() == {"master/wave": withheld, "master/state": 2}
    assert rec.tick_step == {f"teleop/{RIG}/master/wave": 1, f"teleop/{RIG}/master/state": every}
