"""The relay's logic, free of I/O: per-packet loss decisions, delay/jitter/ordering, the release
queue and the energy ledger — the same decisions and the same accounting as the simulator
(:func:`teleop.shared.core.sim.channel_trace`, :func:`teleop.shared.core.sim._ledger`).

Per packet made at tick k (``seq`` = k, ``t`` = k·dt) arriving from a site:

- longer than :func:`teleop.shared.core.messages.max_payload_bytes` (checked on the sample's length, before it is
  copied or decoded), malformed, truncated, wrong-type, non-finite, t ≠ seq·dt (± dt/2) or far ahead
  of the rig clock (:func:`teleop.shared.core.messages.check_wave`, the sites' validator too):
  counted in ``bad`` and dropped; not newer than the newest seen from that sender: ``stale``, dropped;
  made more than ``late_after_s`` (the watchdog) before the relay's current tick on arrival (before any
  delay of its own), or held past its release tick by more than that (the relay itself stalled):
  ``late``, dropped — it waited in a socket or a queue, or came from a site catching up after a stall,
  and forwarding it would couple the robots to a past state;
- energy in: dt·|w|²/2 (:func:`teleop.shared.core.energy.wave_energy`), booked on receipt;
- (factor, delivered, level) from :meth:`teleop.shared.core.loss.LossStage.decide` — keyed by (seed, direction,
  seq, t) only, so exactly the simulator's decision for that packet; a dropped packet counts in ``dropped``
  and ``lost``, a delivered one with factor 0 (``scale`` mode) in ``lost``;
- arrival tick from :func:`teleop.shared.core.link.arrival_ticks` (delay + jitter), kept first-in-first-out unless
  ``channel.reorder``; the packet is released at the start of tick arrive − 1 (rig time), so it is at
  the receiver for tick ``arrive`` as in the simulator; energy out dt·|L w|²/2 and ``generated``
  (:func:`teleop.shared.core.energy.generated_energy`) are booked at release, with ``delivered``. The energies of
  the booked packets are summed in batches (:meth:`RelayCore.settle`, before every stats message).

``LossStage.decide`` and ``arrival_ticks`` cost 15–200 µs per call for one packet (numpy overhead;
the counter-based draws dominate), more than the whole hop should. Because they are pure functions
of (seq, t) they are evaluated ahead of time for blocks of upcoming seqs (t = seq·dt, the value every
sender uses, bit for bit), and a packet looks its decision up; a packet whose t is not exactly
seq·dt is decided on its own, with the same call. ``gilbert-elliott`` carries the chain's state
through consecutive seqs, which the blocks do in order (a seq that goes backwards restarts the chain,
as in :class:`LossStage`).
"""

from __future__ import annotations

import contextlib
import copy
import heapq
import threading
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from teleop.shared.core.config import ChannelCfg
from teleop.shared.core.energy import generated_energy, wave_energy
from teleop.shared.core.link import arrival_ticks
from teleop.shared.core.loss import TO_MASTER, TO_SLAVE, LossStage
from teleop.shared.core.messages import BadPacket, ChannelStats, RelayedWave, check_wave, encode

__all__ = ["DIRECTIONS", "Direction", "RelayCore"]

F64 = NDArray[np.float64]
DIRECTIONS = {TO_SLAVE: "channel/to_slave", TO_MASTER: "channel/to_master"}
T_INDEPENDENT = ("none", "bernoulli", "gilbert-elliott")


@dataclass
class _Block:
    seq0: int
    factor: list[float]
    delivered: list[bool]
    level: list[float]
    arrive: list[int]


@dataclass
class Direction:
    """One direction of the channel: its loss stage, decision blocks, ordering state and counters."""

    direction: int
    ch: ChannelCfg
    seed: int
    rate_hz: float
    block_size: int
    stage: LossStage = field(init=False)
    blocks: list[_Block] = field(default_factory=list)
    last_seq: int = -1
    last_arrive: int = -1
    level: float = 1.0  # L of the last packet decided (for stats)

    def __post_init__(self) -> None:
        self.stage = LossStage(self.ch.loss, self.seed, self.direction)

    def reconfigure(self, ch: ChannelCfg, ready: tuple[LossStage, _Block] | None = None) -> None:
        """New settings from the next packet on; ``ready``: their stage and first block, computed
        beforehand by :meth:`precompute` (off the lock: a block can take tens of ms)."""
        self.ch = ch
        if ready is not None and ready[0].cfg == ch.loss:
            self.stage, first = ready
            self.blocks = [first]
        else:
            self.stage = LossStage(ch.loss, self.seed, self.direction)
            self.blocks.clear()

    def precompute(self, ch: ChannelCfg, seq0: int) -> tuple[LossStage, _Block]:
        """The stage of settings ``ch`` and its block of decisions from ``seq0``, without touching this
        direction (no lock needed)."""
        fresh = Direction(self.direction, ch, self.seed, self.rate_hz, self.block_size)
        return fresh.stage, fresh._compute(seq0)

    def prepare(self, seq0: int) -> None:
        """Decisions from ``seq0`` on, before any packet (a relay joining a running rig: the first
        packet would otherwise pay for the block, e.g. a Gilbert–Elliott chain stepped from seq 0)."""
        if not self.blocks:
            self.blocks = [self._compute(max(0, seq0))]

    def restart(self) -> None:
        """A new epoch: seqs start again."""
        self.stage = LossStage(self.ch.loss, self.seed, self.direction)
        self.blocks.clear()
        self.last_seq = -1
        self.last_arrive = -1

    def _compute(self, seq0: int) -> _Block:
        seq = np.arange(seq0, seq0 + self.block_size, dtype=np.int64)
        t = seq.astype(np.float64) * (1.0 / self.rate_hz)
        factor, delivered, level = self.stage.decide(seq, t)
        arrive = arrival_ticks(self.ch, self.seed, self.direction, seq, self.rate_hz)
        return _Block(seq0, factor.tolist(), delivered.tolist(), level.tolist(), arrive.tolist())

    def prefetch(self, lock: threading.Lock | None = None) -> None:
        """Keep decisions ready for the next block of seqs (called from the relay's tick, off the packet
        path). With the callbacks' ``lock``, a stateless model's block (a periodic form with thousands
        of terms takes up to 0.2 s) is computed without holding it; the Gilbert–Elliott chain, whose
        stage the packets' off-grid decisions also advance, only under it (a block is 250 steps)."""
        guard = lock if lock is not None else contextlib.nullcontext()
        with guard:
            if self.last_seq < 0:
                return
            end = self.blocks[-1].seq0 + self.block_size if self.blocks else None
            if end is not None and self.last_seq + self.block_size // 2 < end:
                start = None
            else:
                start = end if end is not None and end > self.last_seq else self.last_seq + 1
            stage = self.stage
            if start is not None and (self.stage.stateful or lock is None):
                self.blocks.append(self._compute(start))
                start = None
            while len(self.blocks) > 1 and self.blocks[0].seq0 + self.block_size <= self.last_seq:
                self.blocks.pop(0)
        if start is None:
            return
        block = self._compute(start)  # pure for these models: reads only the settings
        with guard:  # unless reconfigured or re-blocked by a packet meanwhile
            now_end = self.blocks[-1].seq0 + self.block_size if self.blocks else None
            if self.stage is stage and now_end == end:
                self.blocks.append(block)

    def decide(self, seq: int, t: float) -> tuple[float, bool, float, int]:
        """(factor, delivered, level, raw arrival tick) of one packet."""
        exact = t == seq * (1.0 / self.rate_hz) or self.ch.loss.model in T_INDEPENDENT
        if exact:
            for b in reversed(self.blocks):
                i = seq - b.seq0
                if 0 <= i < self.block_size:
                    return b.factor[i], b.delivered[i], b.level[i], b.arrive[i]
            if not self.blocks or seq >= self.blocks[-1].seq0:
                b = self._compute(seq)  # first packet, or a jump ahead: decide from here on, in order
                self.blocks = [b]
                return b.factor[0], b.delivered[0], b.level[0], b.arrive[0]
        # Off the grid (or a seq behind every block): decide this one packet on its own. A
        # Gilbert–Elliott chain is stepped on a copy: this packet must not move the chain the blocks
        # continue from (it would restart it, and every later decision would differ from the sim's).
        stage = copy.copy(self.stage) if self.stage.stateful else self.stage
        f, d, lv = stage.decide(seq, t)
        a = arrival_ticks(self.ch, self.seed, self.direction, np.array([seq], dtype=np.int64), self.rate_hz)
        return float(f[0]), bool(d[0]), float(lv[0]), int(a[0])


@dataclass(order=True)
class _Held:
    release: int
    order: int
    direction: int = field(compare=False)
    payload: bytes = field(compare=False)
    wave_in: list[float] = field(compare=False)
    factor: float = field(compare=False)
    origin_ns: int = field(compare=False, default=0)


class RelayCore:
    """Both directions, the release heap and the ledger. Not thread-safe: the caller holds a lock."""

    def __init__(
        self,
        ch: ChannelCfg,
        seed: int,
        rate_hz: float,
        n_joints: int,
        block_s: float = 0.25,
        late_after_s: float = 0.0,
    ) -> None:
        self.dt = 1.0 / rate_hz
        self.late_ticks = max(1, round(late_after_s * rate_hz)) if late_after_s > 0 else 0  # 0: no age check
        self.rate_hz = rate_hz
        self.n = n_joints
        self.ch = ch
        self.max_ahead = max(10, round(rate_hz))
        size = max(16, round(block_s * rate_hz))
        self.dirs = {d: Direction(d, ch, seed, rate_hz, size) for d in DIRECTIONS}
        self.heap: list[_Held] = []
        self._order = 0
        self.energy = 0.0
        self.generated = 0.0
        self.delivered = 0
        self.dropped = 0
        self.lost = 0  # dropped, or delivered with L = 0 (scale mode): the wave did not get through
        self.bad = 0
        self.stale = 0
        self.late = 0
        self.last_bad = ""
        self._in: list[list[float]] = []
        self._out_waves: list[list[float]] = []
        self._out_factors: list[float] = []

    def reconfigure(self, ch: ChannelCfg, ready: dict[int, tuple[LossStage, _Block]] | None = None) -> None:
        self.ch = ch
        for k, d in self.dirs.items():
            d.reconfigure(ch, (ready or {}).get(k))

    def precompute(self, ch: ChannelCfg) -> dict[int, tuple[LossStage, _Block]]:
        """For :meth:`reconfigure`: each direction's new stage and first block, from just after the
        newest packet seen. Reads only ``last_seq``: call it without the lock, then reconfigure under it."""
        return {k: d.precompute(ch, d.last_seq + 1) for k, d in self.dirs.items() if d.last_seq >= 0}

    def prepare(self, tick: int) -> None:
        """Decisions ready for the packets of a running rig at ``tick`` (from 100 ms before it)."""
        for d in self.dirs.values():
            d.prepare(tick - round(0.1 * self.rate_hz))

    def restart(self) -> None:
        for d in self.dirs.values():
            d.restart()
        self.heap.clear()

    def reset_ledger(self) -> None:
        """Zero the ledger (an operator ``reset``) but keep the packets in flight: E_ch restarts at the
        energy they hold, Σ dt·|w|²/2 over the heap, since they entered before the reset and are
        booked out after it (zeroing it outright let their release drive E_ch below 0)."""
        self.settle()
        held = [h.wave_in for h in self.heap]
        self.energy = float(np.sum(wave_energy(np.array(held), self.dt))) if held else 0.0
        self.generated = 0.0

    def prefetch(self, lock: threading.Lock | None = None) -> None:
        for d in self.dirs.values():
            d.prefetch(lock)

    def _bad(self, why: str) -> None:
        self.bad += 1
        self.last_bad = why

    def receive(self, direction: int, data: object, now_tick: int, origin_ns: int = 0) -> list[tuple[int, bytes, int]]:
        """Take one packet from a site (``data``: bytes or the Zenoh sample's ZBytes, measured before
        it is copied; ``origin_ns``: its sender's stamp, passed on); returns what to publish now, in
        order: (direction, payload, origin_ns) of every held packet that is due, then this one if it
        is due too (else it waits in the queue)."""
        try:
            pkt = check_wave(data, self.n, self.dt, now_tick, self.max_ahead)
        except BadPacket as e:
            self._bad(str(e))
            return []
        if self.late_ticks and now_tick - pkt.seq > self.late_ticks:
            self.late += 1  # never entered the channel: no energy booked
            return []
        d = self.dirs[direction]
        if pkt.seq <= d.last_seq:
            self.stale += 1
            return []
        d.last_seq = pkt.seq
        self._in.append(pkt.wave)
        factor, delivered, level, arrive = d.decide(pkt.seq, pkt.t)
        d.level = level
        if not delivered:
            self.dropped += 1
            self.lost += 1
            return []
        if factor == 0.0:
            self.lost += 1
        if not self.ch.reorder:
            arrive = max(arrive, d.last_arrive)
            d.last_arrive = arrive
        payload = encode(RelayedWave(pkt.seq, pkt.t, [factor * x for x in pkt.wave], factor))
        release = arrive - 1
        if release <= now_tick:
            ready = self.due(now_tick) if self.heap else []
            self._book(pkt.wave, factor)
            ready.append((direction, payload, origin_ns))
            return ready
        self._order += 1
        heapq.heappush(self.heap, _Held(release, self._order, direction, payload, pkt.wave, factor, origin_ns))
        return []

    def _book(self, wave_in: list[float], factor: float) -> None:
        self._out_waves.append(wave_in)
        self._out_factors.append(factor)
        self.delivered += 1

    def settle(self) -> None:
        """Bring the ledger up to date: the energy of every packet received and released since the
        last call, with the core's functions over the batch (per packet they would cost more than the hop)."""
        if self._in:
            self.energy += float(np.sum(wave_energy(np.array(self._in), self.dt)))
            self._in.clear()
        if self._out_waves:
            w = np.array(self._out_waves)
            f = np.array(self._out_factors)
            self.energy -= float(np.sum(wave_energy(f[:, None] * w, self.dt)))
            self.generated += float(np.sum(generated_energy(w, f, self.dt)))
            self._out_waves.clear()
            self._out_factors.clear()

    def due(self, now_tick: int) -> list[tuple[int, bytes, int]]:
        """(direction, payload, origin_ns) of every held packet whose release tick has come, in order."""
        out = []
        while self.heap and self.heap[0].release <= now_tick:
            h = heapq.heappop(self.heap)
            if self.late_ticks and h.release < now_tick - self.late_ticks:
                self.late += 1  # held past its time by a stall: booked in, never out (the passive side)
                continue
            self._book(h.wave_in, h.factor)
            out.append((h.direction, h.payload, h.origin_ns))
        return out

    def stats(self, t: float) -> ChannelStats:
        """The ``channel/stats`` message at rig time ``t`` (the ledger settled first)."""
        self.settle()
        loss = self.ch.loss
        return ChannelStats(
            t=t,
            L=self.dirs[TO_SLAVE].level,
            L_to_master=self.dirs[TO_MASTER].level,
            delivered=self.delivered,
            dropped=self.dropped,
            lost=self.lost,
            energy=self.energy,
            generated=self.generated,
            model=loss.model,
            apply=loss.apply,
            rate=loss.rate,
            period_s=loss.period_s,
            delay_s=self.ch.delay_s,
            in_flight=len(self.heap),
        )
