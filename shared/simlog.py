"""Write a simulation to MCAP with every topic of the data contract at every tick (DESIGN §5).

Times are rig time: ``publish_time`` is when the sender made the message, ``log_time`` when the
simulator "wrote" it (the same tick, or the relay's release tick for the channel's outputs).
"""

from __future__ import annotations

import heapq
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from shared.messages import encode, topics
from shared.mcaplog import LogWriter
from shared.sim import SimResult

__all__ = ["write_log"]

NS = 1_000_000_000


def _iter_messages(res: SimResult, rig: str) -> Iterator[tuple[int, str, bytes]]:
    """(log_time_ns, topic, payload) for one topic family at a time, each in time order."""
    s = res.scenario
    top = topics(rig)
    dt = s.run.dt_s
    n = len(res.t)
    t = res.t.tolist()
    t_ns = [round(x * NS) for x in t]
    loss = s.channel.loss
    for name, sent, tr in (
        ("channel/to_slave", res.u_m, res.to_slave),
        ("channel/to_master", res.v_s, res.to_master),
    ):
        rel = tr.arrive - 1
        ok = tr.delivered & (rel < n)
        idx = np.flatnonzero(ok)
        order = idx[np.argsort(rel[idx], kind="stable")]
        out = (tr.factor[:, None] * sent).tolist()
        fac = tr.factor.tolist()
        rel_l = rel.tolist()
        topic = top[name]
        yield from (
            (t_ns[rel_l[k]], topic, encode({"seq": k, "t": t[k], "wave": out[k], "L": fac[k]}))
            for k in order.tolist()
        )
    for name, sent in (("master/wave", res.u_m), ("slave/wave", res.v_s)):
        w = sent.tolist()
        topic = top[name]
        yield from ((t_ns[k], topic, encode({"seq": k, "t": t[k], "wave": w[k]})) for k in range(n))
    for name, q, qd, r, tau, f, x, st, seq in (
        ("master/state", res.q_m, res.qd_m, res.r_m, res.tau_m, res.f_h, res.x_m, res.stored_m, res.rx_seq_m),
        ("slave/state", res.q_s, res.qd_s, res.r_s, res.tau_s, res.f_e, res.x_s, res.stored_s, res.rx_seq_s),
    ):
        ql, qdl, rl, taul, fl, xl, stl, seql = (
            a.tolist() for a in (q, qd, r, tau, f, x, st, seq)
        )
        topic = top[name]
        yield from (
            (
                t_ns[k],
                topic,
                encode({
                    "seq": k, "t": t[k], "q": ql[k], "qd": qdl[k], "r": rl[k], "tau": taul[k], "f_ext": fl[k],
                    "x": xl[k], "stored": stl[k], "late_us": 0.0,
                    "rx_age_us": (k - seql[k]) * dt * 1e6 if seql[k] >= 0 else -1.0, "rx_seq": seql[k],
                }),
            )
            for k in range(n)
        )
    lv, lvm = res.to_slave.level.tolist(), res.to_master.level.tolist()
    dl, dr, en, ge = (a.tolist() for a in (res.delivered, res.dropped, res.energy, res.generated))
    topic = top["channel/stats"]
    yield from (
        (
            t_ns[k],
            topic,
            encode({
                "t": t[k], "L": lv[k], "L_to_master": lvm[k], "delivered": dl[k], "dropped": dr[k],
                "energy": en[k], "generated": ge[k], "model": loss.model, "apply": loss.apply,
                "rate": loss.rate, "period_s": loss.period_s, "delay_s": s.channel.delay_s,
            }),
        )
        for k in range(n)
    )


def write_log(res: SimResult, path: str | Path, rig: str = "sim", scenario_path: str = "") -> int:
    """Write the log; returns the number of messages."""
    meta = {"source": "teleop sim", "scenario": scenario_path, "rig": rig, "rate_hz": str(res.scenario.run.rate_hz)}
    with LogWriter(path, chunk_size=4 << 20, metadata=meta) as w:
        for name in ("master/wave", "slave/wave", "channel/to_slave", "channel/to_master", "master/state",
                     "slave/state", "channel/stats"):
            w.channel(topics(rig)[name])
        # Each family is already in time order; merge them so the file is in log-time order.
        families = _families(res, rig)
        for log_ns, topic, data in heapq.merge(*families, key=lambda m: m[0]):
            w.write(topic, data, log_ns, log_ns)
        return w.count


def _families(res: SimResult, rig: str) -> list[Iterator[tuple[int, str, bytes]]]:
    # _iter_messages yields families back to back; split them by topic lazily via separate generators.
    gen = _iter_messages(res, rig)
    buckets: dict[str, list[tuple[int, str, bytes]]] = {}
    for m in gen:
        buckets.setdefault(m[1], []).append(m)
    return [iter(v) for v in buckets.values()]
