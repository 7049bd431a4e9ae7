"""Write a simulation to MCAP with every topic of the data contract at every tick (docs/design.md §5).

Times are ``start_ns`` + rig time (``teleop sim``: its wall-clock start, so the log has a real date):
``log_time`` = ``publish_time`` = the tick that made the message (the relay's release tick for the
channel's outputs). The file is in log-time order; messages of one tick keep a fixed topic order
(channel outputs, waves, states, stats, then the Foxglove topics of :mod:`teleop.shared.log.foxglove`: transforms,
scene and tracking error at ``scene_hz``, and a ``started`` and a ``stopped`` log line).

:func:`write_log` is the fast path: for a slice of ticks at a time it builds every payload of a topic
with one msgspec call over rows made from whole columns, and :class:`teleop.shared.log.mcaplog.BulkWriter`
writes the chunks in bulk (the slices change nothing in the file; they keep the encoded log out of
memory: :func:`encode_log` is the whole log at once). :func:`write_log_stream` is the
straightforward one (one message built by keyword and one ``LogWriter.write`` each, ≈ 15× slower); the two produce
the same file, and the tests hold them to that.
"""

from __future__ import annotations

import gc
import heapq
import itertools
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np
from numpy.typing import NDArray

from teleop.shared.core.messages import ChannelStats, RelayedWave, SiteState, WavePacket, encode, topics
from teleop.shared.core.sim import Interrupted, SimResult
from teleop.shared.log import foxglove as fx
from teleop.shared.log.mcaplog import BulkWriter, LogWriter, Provenance

__all__ = ["LogBatch", "encode_log", "write_log", "write_log_stream"]

NS = 1_000_000_000
CHUNK_SIZE = 4 << 20
SLICE_TICKS = 1 << 14  # ticks encoded at a time by write_log: ≈ 115 000 messages, tens of MB
# Channel registration order (channel ids 1..7) and, separately, the order of the topic families
# within one tick of the file.
CHANNEL_ORDER = (
    "master/wave",
    "slave/wave",
    "channel/to_slave",
    "channel/to_master",
    "master/state",
    "slave/state",
    "channel/stats",
)
FAMILY_ORDER = (
    "channel/to_slave",
    "channel/to_master",
    "master/wave",
    "slave/wave",
    "master/state",
    "slave/state",
    "channel/stats",
)


# The payloads are the contract's messages (teleop.shared.core.messages), made row by row from whole
# columns: msgspec encodes a Struct's fields in declaration order, the contract's order on the wire.
_encoder = msgspec.json.Encoder()


@dataclass
class LogBatch:
    """Every message of a log, in file order: message i is on ``topics[channel[i]]``."""

    topics: list[str]
    channel: NDArray[np.int64]
    log_time_ns: NDArray[np.int64]
    publish_time_ns: NDArray[np.int64]
    payloads: list[bytes]

    def __len__(self) -> int:
        return len(self.payloads)


def _lines(rows: Iterator[msgspec.Struct]) -> list[bytes]:
    """One JSON object per row, encoded in a single call (newline-delimited, then split)."""
    out = _encoder.encode_lines(rows).split(b"\n")
    out.pop()  # after the last newline
    return out


def _release_order(res: SimResult) -> dict[str, tuple[NDArray[np.int64], NDArray[np.int64]]]:
    """Per relay output: the seqs of the packets it delivered within the run, in release order (their
    release tick, arrive − 1; ties in seq order), and those release ticks (ascending)."""
    n = len(res.t)
    out = {}
    for name, tr in (("channel/to_slave", res.to_slave), ("channel/to_master", res.to_master)):
        rel = tr.arrive - 1
        idx = np.flatnonzero(tr.delivered & (rel < n))
        order = idx[np.argsort(rel[idx], kind="stable")]
        out[name] = (order, rel[order])
    return out


def _families(
    res: SimResult, lo: int, hi: int, released: dict[str, tuple[NDArray[np.int64], NDArray[np.int64]]]
) -> dict[str, tuple[NDArray[np.int64], list[bytes]]]:
    """Per topic family, the messages logged in ticks [lo, hi): (log_time_ns of each, payloads), each
    family in time order."""
    s = res.scenario
    t = res.t
    t_ns = np.rint(t[lo:hi] * NS).astype(np.int64)
    seq = np.arange(lo, hi, dtype=np.int64)
    seq_l, t_l = seq.tolist(), t[lo:hi].tolist()
    out: dict[str, tuple[NDArray[np.int64], list[bytes]]] = {}
    for name, sent, tr in (
        ("channel/to_slave", res.u_m, res.to_slave),
        ("channel/to_master", res.v_s, res.to_master),
    ):
        # The relay's output: packets it delivered, at their release tick (arrive − 1), in release order.
        order_all, rel_all = released[name]
        a, b = np.searchsorted(rel_all, (lo, hi), side="left").tolist()
        order = order_all[a:b]
        relayed = map(
            RelayedWave,
            order.tolist(),
            t[order].tolist(),
            (tr.factor[order, None] * sent[order]).tolist(),
            tr.factor[order].tolist(),
        )
        out[name] = (np.rint(t[rel_all[a:b]] * NS).astype(np.int64), _lines(relayed))
    for name, sent in (("master/wave", res.u_m), ("slave/wave", res.v_s)):
        out[name] = (t_ns, _lines(map(WavePacket, seq_l, t_l, sent[lo:hi].tolist())))
    dt = s.run.dt_s
    for name, q, qd, r, tau, f, x, st, rx in (
        ("master/state", res.q_m, res.qd_m, res.r_m, res.tau_m, res.f_h, res.x_m, res.stored_m, res.rx_seq_m),
        ("slave/state", res.q_s, res.qd_s, res.r_s, res.tau_s, res.f_e, res.x_s, res.stored_s, res.rx_seq_s),
    ):
        # Age of the wave in use, t − t_packet, in µs (−1 when none): the same float operations as
        # the per-message path, (k − seq)·dt·1e6.
        rx = rx[lo:hi]
        age = np.where(rx >= 0, (seq - rx) * dt * 1e6, -1.0)
        states = map(
            SiteState,
            seq_l,
            t_l,
            q[lo:hi].tolist(),
            qd[lo:hi].tolist(),
            r[lo:hi].tolist(),
            tau[lo:hi].tolist(),
            f[lo:hi].tolist(),
            x[lo:hi].tolist(),
            st[lo:hi].tolist(),
            itertools.repeat(0.0),
            age.tolist(),
            rx.tolist(),
        )
        out[name] = (t_ns, _lines(states))
    loss = s.channel.loss
    stats = map(
        ChannelStats,
        t_l,
        res.to_slave.level[lo:hi].tolist(),
        res.to_master.level[lo:hi].tolist(),
        res.delivered[lo:hi].tolist(),
        res.dropped[lo:hi].tolist(),
        res.lost[lo:hi].tolist(),
        res.energy[lo:hi].tolist(),
        res.generated[lo:hi].tolist(),
        itertools.repeat(loss.model),
        itertools.repeat(loss.apply),
        itertools.repeat(loss.rate),
        itertools.repeat(loss.period_s),
        itertools.repeat(s.channel.delay_s),
    )
    out["channel/stats"] = (t_ns, _lines(stats))
    return out


@contextmanager
def _gc_paused() -> Iterator[None]:
    """Encoding makes millions of short-lived containers (the rows' lists and Structs), none in a
    cycle; the cyclic collector would traverse them again and again (it doubles the encode time)."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def encode_log(res: SimResult, rig: str = "sim", start_ns: int = 0, scene_hz: float = fx.SCENE_HZ) -> LogBatch:
    """All messages of the run's log, encoded, in file order (log time; within one log time, the
    family order ``FAMILY_ORDER`` then ``FOXGLOVE_ORDER``; within a family, its own order). Times are
    ``start_ns`` + rig time; ``scene_hz``: see :func:`write_log`."""
    released = _release_order(res)
    return _encode_ticks(res, rig, 0, len(res.t), released, _Foxglove(res, released, start_ns, scene_hz))


def _encode_ticks(
    res: SimResult,
    rig: str,
    lo: int,
    hi: int,
    released: dict[str, tuple[NDArray[np.int64], NDArray[np.int64]]],
    fox: _Foxglove | None = None,
) -> LogBatch:
    """The messages logged in ticks [lo, hi), in file order. The file order sorts by log time, then
    family, then position within the family, so the slices of consecutive tick ranges, laid end to
    end, are the whole log's order. ``fox``: the Foxglove topics' state (kept across slices)."""
    with _gc_paused():
        fam = _families(res, lo, hi, released)
        fox_fam = fox.families(lo, hi) if fox is not None else {}
    names = _channel_names(rig)
    # (channel index, family) in family order: the contract's families, then the Foxglove ones
    fams = [(CHANNEL_ORDER.index(name), fam[name]) for name in FAMILY_ORDER]
    fams += [(len(CHANNEL_ORDER) + i, fox_fam[topic]) for i, topic in enumerate(FOXGLOVE_ORDER) if topic in fox_fam]
    log = np.concatenate([f[0] for _c, f in fams])
    chan = np.concatenate([np.full(len(f[1]), c, dtype=np.int64) for c, f in fams])
    payloads = [p for _c, f in fams for p in f[1]]
    # A stable sort by log time of the families laid end to end merges them as heapq.merge would.
    order = np.argsort(log, kind="stable")
    log = log[order] + (fox.start_ns if fox is not None else 0)
    return LogBatch(
        topics=names,
        channel=chan[order],
        log_time_ns=log,
        publish_time_ns=log,
        payloads=[payloads[i] for i in order.tolist()],
    )


def _metadata(res: SimResult, rig: str, scenario_path: str) -> dict[str, str]:
    return {
        "source": "teleop sim",
        "scenario": scenario_path,
        "rig": rig,
        "rate_hz": str(res.scenario.run.rate_hz),
        "receiver_rules": "live" if res.live_rules else "lockstep",
    }


def write_log(
    res: SimResult,
    path: str | Path,
    rig: str = "sim",
    scenario_path: str = "",
    chunk_size: int = CHUNK_SIZE,
    slice_ticks: int = SLICE_TICKS,
    stop: Callable[[], bool] | None = None,
    provenance: Provenance | None = None,
    progress: Callable[[int], None] | None = None,
    start_ns: int = 0,
    scene_hz: float = fx.SCENE_HZ,
) -> int:
    """Write the log (bulk path), encoding ``slice_ticks`` ticks at a time so that the encoded log is
    never all in memory; returns the number of messages. The file does not depend on the slices.
    ``stop``: polled before each slice; True ends the writing with :class:`teleop.shared.core.sim.Interrupted`
    (the file is then left without its summary: the caller discards it). ``provenance``: how the run
    was made (:class:`teleop.shared.log.mcaplog.Provenance`), after the header. ``progress``: called after each
    slice with the ticks written so far. ``start_ns``: wall-clock ns of rig time 0 (``teleop sim``
    passes when the run started): every log and publish time is ``start_ns`` + t. ``scene_hz``: the
    Foxglove scene, transforms and tracking error per second of rig time (docs/foxglove.md)."""
    if slice_ticks < 1:
        raise ValueError("slice_ticks must be at least 1")
    released = _release_order(res)
    n = len(res.t)
    names = _channel_names(rig)
    fox = _Foxglove(res, released, start_ns, scene_hz)
    with BulkWriter(path, names, chunk_size, _metadata(res, rig, scenario_path), provenance) as w:
        for lo in range(0, n, slice_ticks):
            if stop is not None and stop():
                raise Interrupted(float(res.t[lo]), res.scenario.run.duration_s, "log")
            batch = _encode_ticks(res, rig, lo, min(lo + slice_ticks, n), released, fox)
            w.add(batch.channel, batch.log_time_ns, batch.publish_time_ns, batch.payloads)
            del batch
            if progress is not None:
                progress(min(lo + slice_ticks, n))
    return w.count


# ---------------------------------------------------------------- the straightforward path


def _iter_messages(
    res: SimResult, rig: str, start_ns: int = 0, scene_hz: float = fx.SCENE_HZ
) -> Iterator[tuple[int, str, bytes]]:
    """(log_time_ns, topic, payload) for one topic family at a time, each in time order; times are
    ``start_ns`` + rig time."""
    s = res.scenario
    top = topics(rig)
    dt = s.run.dt_s
    n = len(res.t)
    t = res.t.tolist()
    t_ns = [round(x * NS) + start_ns for x in t]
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
            (t_ns[rel_l[k]], topic, encode(RelayedWave(seq=k, t=t[k], wave=out[k], L=fac[k]))) for k in order.tolist()
        )
    for name, sent in (("master/wave", res.u_m), ("slave/wave", res.v_s)):
        w = sent.tolist()
        topic = top[name]
        yield from ((t_ns[k], topic, encode(WavePacket(seq=k, t=t[k], wave=w[k]))) for k in range(n))
    for name, q, qd, r, tau, f, x, st, seq in (
        ("master/state", res.q_m, res.qd_m, res.r_m, res.tau_m, res.f_h, res.x_m, res.stored_m, res.rx_seq_m),
        ("slave/state", res.q_s, res.qd_s, res.r_s, res.tau_s, res.f_e, res.x_s, res.stored_s, res.rx_seq_s),
    ):
        ql, qdl, rl, taul, fl, xl, stl, seql = (a.tolist() for a in (q, qd, r, tau, f, x, st, seq))
        topic = top[name]
        yield from (
            (
                t_ns[k],
                topic,
                encode(
                    SiteState(
                        seq=k,
                        t=t[k],
                        q=ql[k],
                        qd=qdl[k],
                        r=rl[k],
                        tau=taul[k],
                        f_ext=fl[k],
                        x=xl[k],
                        stored=stl[k],
                        late_us=0.0,
                        rx_age_us=(k - seql[k]) * dt * 1e6 if seql[k] >= 0 else -1.0,
                        rx_seq=seql[k],
                    )
                ),
            )
            for k in range(n)
        )
    lv, lvm = res.to_slave.level.tolist(), res.to_master.level.tolist()
    dl, dr, ls, en, ge = (a.tolist() for a in (res.delivered, res.dropped, res.lost, res.energy, res.generated))
    topic = top["channel/stats"]
    yield from (
        (
            t_ns[k],
            topic,
            encode(
                ChannelStats(
                    t=t[k],
                    L=lv[k],
                    L_to_master=lvm[k],
                    delivered=dl[k],
                    dropped=dr[k],
                    lost=ls[k],
                    energy=en[k],
                    generated=ge[k],
                    model=loss.model,
                    apply=loss.apply,
                    rate=loss.rate,
                    period_s=loss.period_s,
                    delay_s=s.channel.delay_s,
                )
            ),
        )
        for k in range(n)
    )
    fox = _Foxglove(res, _release_order(res), start_ns, scene_hz)
    for topic, (log_ns, data) in fox.families(0, n).items():
        yield from ((int(x) + start_ns, topic, d) for x, d in zip(log_ns.tolist(), data, strict=True))


def write_log_stream(
    res: SimResult,
    path: str | Path,
    rig: str = "sim",
    scenario_path: str = "",
    chunk_size: int = CHUNK_SIZE,
    provenance: Provenance | None = None,
    start_ns: int = 0,
    scene_hz: float = fx.SCENE_HZ,
) -> int:
    """Write the same log one message at a time through :class:`LogWriter` (mcap's own Writer),
    from one message built by keyword at a time: slow, but each payload reads like the contract. Returns the count."""
    with LogWriter(
        path, chunk_size=chunk_size, metadata=_metadata(res, rig, scenario_path), provenance=provenance
    ) as w:
        for topic in _channel_names(rig):
            w.channel(topic)
        # Each family is already in time order; merge them so the file is in log-time order.
        buckets: dict[str, list[tuple[int, str, bytes]]] = {}
        for m in _iter_messages(res, rig, start_ns, scene_hz):
            buckets.setdefault(m[1], []).append(m)
        for log_ns, topic, data in heapq.merge(*buckets.values(), key=lambda m: m[0]):
            w.write(topic, data, log_ns, log_ns)
        return w.count


# ---------------------------------------------------------------- Foxglove topics (shared/log/foxglove.py)

FOXGLOVE_ORDER = (fx.TF_TOPIC, fx.SCENE_TOPIC, fx.TRACKING_TOPIC, fx.LOG_TOPIC)  # channels 8..11, in this order


def _channel_names(rig: str) -> list[str]:
    """The log's channels in registration order: the contract's (``CHANNEL_ORDER``), then Foxglove's."""
    return [topics(rig)[name] for name in CHANNEL_ORDER] + list(FOXGLOVE_ORDER)


class _Foxglove:
    """The Foxglove topics of one run, made slice by slice (the ghost integrates across slices):
    transforms, scene and tracking error at the ticks where ``floor(t · scene_hz)`` steps (none if
    ``scene_hz`` ≤ 0), and a ``started`` and a ``stopped`` log line. Timestamps inside the messages
    are ``start_ns`` + rig time; the log times it returns are rig time."""

    def __init__(
        self,
        res: SimResult,
        released: dict[str, tuple[NDArray[np.int64], NDArray[np.int64]]],
        start_ns: int,
        scene_hz: float,
    ) -> None:
        self.res = res
        self.start_ns = start_ns
        self.geo = fx.SceneGeometry.from_scenario(res.scenario)
        self.view = fx.SlaveView(self.geo)
        self.order, self.release_tick = released["channel/to_slave"]
        self.fed = 0  # packets of ``order`` fed to the ghost so far
        if scene_hz > 0:
            step = np.floor(res.t * scene_hz + 1e-9)
            self.frames = np.flatnonzero(np.diff(step, prepend=-1.0) > 0)
        else:
            self.frames = np.zeros(0, dtype=np.int64)

    def families(self, lo: int, hi: int) -> dict[str, tuple[NDArray[np.int64], list[bytes]]]:
        """Per Foxglove topic, its messages in ticks [lo, hi): (rig-time ns of each, payloads)."""
        res, geo, view = self.res, self.geo, self.view
        n = len(res.t)
        a, b = np.searchsorted(self.frames, (lo, hi)).tolist()
        ticks = self.frames[a:b]
        rig_ns = np.rint(res.t[ticks] * NS).astype(np.int64)
        tf, scene, track = [], [], []
        # The packets the ghost takes in by the last frame, as Python numbers (one conversion each).
        fed = self.fed
        end = int(np.searchsorted(self.release_tick, ticks[-1], side="right")) if len(ticks) else fed
        pkt = self.order[fed:end]
        rel_l, t_l = self.release_tick[fed:end].tolist(), res.t[pkt].tolist()
        w_l = (res.to_slave.factor[pkt, None] * res.u_m[pkt]).tolist()
        i, n_fed = 0, end - fed
        for k, ns in zip(ticks.tolist(), rig_ns.tolist(), strict=True):
            q_m, q_s = res.q_m[k].tolist(), res.q_s[k].tolist()
            view.start(q_m)
            while i < n_fed and rel_l[i] <= k:
                view.feed(t_l[i], w_l[i])
                i += 1
            wall = self.start_ns + ns
            tf.append(encode(fx.frame_transforms(geo, q_m, q_s, view.q, wall)))
            scene.append(encode(fx.scene_update(geo, q_m, q_s, float(res.to_slave.level[k]), wall)))
            track.append(encode(fx.tracking(float(res.t[k]), q_m, q_s)))
        self.fed = fed + i
        log_ticks, logs = [], []
        s = res.scenario
        for k, event, detail in (
            (0, "started", {"duration_s": s.run.duration_s, "rate_hz": s.run.rate_hz, "title": s.title}),
            (n - 1, "stopped", {"ticks": n}),
        ):
            if lo <= k < hi:
                ns = round(float(res.t[k]) * NS)
                log_ticks.append(ns)
                ev = {"t": float(res.t[k]), "source": "sim", "event": event, "detail": detail}
                logs.append(encode(fx.log_message(ev, self.start_ns + ns)))
        return {
            fx.TF_TOPIC: (rig_ns, tf),
            fx.SCENE_TOPIC: (rig_ns, scene),
            fx.TRACKING_TOPIC: (rig_ns.copy(), track),
            fx.LOG_TOPIC: (np.asarray(log_ticks, dtype=np.int64), logs),
        }
