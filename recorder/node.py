"""The recorder (``teleop record``) and log recovery (``teleop recover``).

Recording: one subscriber on ``teleop/<rig>/**`` with a Rust-side ring (64k samples, ~10 s of a 1 kHz
rig; no Python runs on Zenoh's threads, so nothing contends with the writer); the main thread takes
what it holds every 5 ms and writes it to MCAP (:class:`teleop.shared.log.mcaplog.LogWriter`: zstd chunks, one
JSON Schema per topic, the file locked against a second writer). ``log_time`` is rig time on the
wall clock, epoch + t, for a message that carries ``t`` once the rig's epoch is known, else when the
recorder took the message; ``publish_time`` is the sender's wall-clock stamp of the put (its
attachment, :mod:`teleop.shared.runtime.stamps`), or the receipt time for a put without one
(:meth:`Recorder.log_time_ns`, docs/foxglove.md). It also writes the Foxglove topics derived from
what it records (``/foxglove/*``, :class:`teleop.shared.log.foxglove.LiveDeriver`). Payloads that are
not a JSON object are counted and not written (the file's channels promise JSON). The writer flushes
— closes its chunk and writes it out — every ``flush_s`` (0.5 s): a killed recorder loses at most
that much, and ``recover`` gets the rest back.

Loss: every put carries its publisher's id and counter (:func:`teleop.shared.runtime.stamps.put_counter`), so what a
publisher put and the recorder never got — a ring that overflowed (Zenoh then drops the oldest,
silently), a sender's queue that dropped — is a gap between two consecutive counters of that
publisher, on every topic (:class:`LossCount`). At its stop the recorder writes its account (what it
received, wrote and lost, per topic) into the log as the ``recorder`` metadata record.

Provenance: the first scenario the master puts on ``teleop/<rig>/scenario`` (or answers a query
with, :mod:`teleop.shared.runtime.scenario_topic`) goes into the log as its ``provenance`` metadata and its
``scenario.toml`` attachment (:meth:`Recorder.take_scenario`), as ``teleop sim`` writes them.

Recovery: an MCAP file whose writer never called ``finish()`` has no summary or footer, but every
chunk it completed is intact. :func:`recover` streams the records (schemas, channels, messages,
metadata, attachments) chunk by chunk, stops at the first truncated or corrupt one, and writes a new,
complete file.
It calls the source complete only when its summary was read intact and lists exactly the messages
that were recovered.
"""

from __future__ import annotations

import json
import math
import os
import time
import tomllib
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from teleop.shared.core.config import parse_scenario
from teleop.shared.core.errors import UserError, write_replacing
from teleop.shared.core.messages import Event, RelayedWave, SiteState, encode
from teleop.shared.log import foxglove as fx
from teleop.shared.log.mcaplog import PROFILE, LogWriter, log_writer_of
from teleop.shared.runtime.epoch import parse_epoch
from teleop.shared.runtime.scenario_topic import KEY as SCENARIO_KEY
from teleop.shared.runtime.scenario_topic import parse_scenario_message
from teleop.shared.runtime.stamps import ATTACHMENT, ATTACHMENT_RELAYED, COUNTER_MAGIC, put_counter, send_time_ns

__all__ = ["LossCount", "Recorder", "RecoverReport", "recover", "short_topic"]


def short_topic(topic: str) -> str:
    """``teleop/<rig>/master/state`` → ``master/state`` (other names as they are)."""
    parts = topic.split("/", 2)
    return parts[2] if len(parts) == 3 and parts[0] == "teleop" else topic


class LossCount:
    """Messages put that did not arrive, from the publishers' counters: per publisher, a jump from
    counter a to b > a + 1 is b − a − 1 lost; a counter below the last one seen is a late arrival of
    one already counted lost (Zenoh keeps one publisher's puts in order on a link, so it is rare)."""

    def __init__(self) -> None:
        self._last: dict[int, int] = {}  # publisher id → the highest counter seen
        self.lost: Counter[str] = Counter()  # by topic
        self.late: Counter[str] = Counter()

    def see(self, topic: str, pub_id: int, n: int) -> None:
        last = self._last.get(pub_id)
        if last is None or n > last:
            if last is not None and n > last + 1:
                self.lost[topic] += n - last - 1
            self._last[pub_id] = n
        elif n < last and self.lost[topic] > 0:
            self.lost[topic] -= 1
            self.late[topic] += 1

    @property
    def total(self) -> int:
        return sum(self.lost.values())

    def by_topic(self) -> dict[str, int]:
        """Lost messages per short topic name, largest first (only topics that lost any)."""
        out: Counter[str] = Counter()
        for topic, k in self.lost.items():
            if k:
                out[short_topic(topic)] += k
        return dict(out.most_common())

    def text(self) -> str:
        """``master/state: 9471, master/wave: 3``."""
        return ", ".join(f"{t}: {k}" for t, k in self.by_topic().items())


TICK_TOPICS = ("master/state", "master/wave", "slave/state", "slave/wave")  # one message per tick, seq = tick
SILENT_S = 1.0  # a tick topic that said nothing this long before the stop, with the rig's clock running


RIG_STAMP_SKEW_S = 60.0  # a message's epoch + t this far from its receipt is not trusted as its log time
_SKEW_NS = round(RIG_STAMP_SKEW_S * 1e9)  # an integer: exact comparisons with ns
_ATT1_SIZE, _ATT2_SIZE = ATTACHMENT.size, ATTACHMENT_RELAYED.size


def _scene_geometry(data: bytes) -> fx.SceneGeometry | None:
    """The scene geometry of a ``teleop/<rig>/scenario`` payload, or None if it holds no valid scenario."""
    got = parse_scenario_message(data)
    if got is None:
        return None
    try:
        return fx.SceneGeometry.from_scenario(parse_scenario(tomllib.loads(got[0])))
    except Exception:  # any fault of a payload from the bus: the scene keeps its geometry
        return None


def _fields_of(message: type[msgspec.Struct], name: str) -> Any:
    """A Struct with the fields of a contract message (:mod:`teleop.shared.core.messages`), each decoded as
    the untyped decoder would (``Any``, None if missing). A payload with any other field fails and
    takes the full decode, so one that decodes here is exactly one the untyped decoder takes as a
    JSON object (the skipped fields of a lenient Struct would escape its UTF-8 and number-range
    checks). The recorder keeps what it gets, valid or not: it is evidence."""
    fields = [(f.name, Any, None) for f in msgspec.structs.fields(message)]
    return msgspec.defstruct(name, fields, forbid_unknown_fields=True, gc=False)


_Wave = _fields_of(RelayedWave, "_Wave")  # the wave topics (a site's packets have no L)
_State = _fields_of(SiteState, "_State")


# How write() handles a topic (by its short name, found once per key): the decoder of its fields,
# whether it is a tick topic, and what the Foxglove deriver takes of it.
_FULL, _PLAIN, _MASTER_STATE, _SLAVE_STATE, _TO_SLAVE = range(5)


class Recorder:
    """Writes what the subscriber's ring holds, from the owner's thread (``pump``)."""

    def __init__(self, path: str | Path, metadata: dict[str, str] | None = None, flush_s: float = 0.5) -> None:
        self.writer = LogWriter(path, metadata=metadata)
        self.path = Path(path)
        self.flush_s = flush_s
        self._next_flush = time.monotonic() + flush_s
        self.counts: Counter[str] = Counter()
        self.bad: Counter[str] = Counter()
        self.received = 0
        self.loss = LossCount()
        self._loss_last = self.loss._last  # write() advances a publisher's counter by one itself
        self.newest_ns = 0  # the latest send stamp of a message taken
        self._decoder = msgspec.json.Decoder()
        self._wave_decoder = msgspec.json.Decoder(_Wave)
        self._state_decoder = msgspec.json.Decoder(_State)
        self._routes: dict[str, tuple[str, int, Any, bool]] = {}  # key → its route (_route)
        self._event_decoder = msgspec.json.Decoder(Event)
        self.epoch_ns: int | None = None  # the rig's, once an announcement went by (for rig time)
        self.rate_hz: float | None = None
        self.last_tick: dict[str, tuple[int, int]] = {}  # tick topic → (last seq, its send stamp)
        self.tick_step: dict[str, int] = {}  # tick topic → ticks between its messages (_next_tick)
        self.stopped_t: dict[str, float] = {}  # site → rig time of its `stopped` event
        self.stopped_seen: set[str] = set()  # every source whose `stopped` event is written (recorder/ack)
        self.silent: dict[str, tuple[int, int]] = {}  # tick topic → (last seq, ticks due after it): see tail()
        self.foxglove = fx.LiveDeriver()  # the derived /foxglove/* topics (docs/foxglove.md)
        self.scenario_fields: dict[str, str] | None = None  # the provenance taken (take_scenario)

    def pump(self, samples: Iterable[Any]) -> int:
        """Write these Zenoh samples (log_time: now, as each is taken); flush if due. Returns the
        number taken."""
        n = 0
        for sample in samples:
            att = sample.attachment
            data = sample.payload.to_bytes()
            self.write(str(sample.key_expr), time.time_ns(), data, None if att is None else att.to_bytes())
            n += 1
        now = time.monotonic()
        if now >= self._next_flush:
            self.writer.flush()
            self._next_flush = now + self.flush_s
        return n

    def _route(self, topic: str) -> tuple[str, int, Any, bool]:
        """(short name, kind, fields decoder or None for the full decode, tick topic) of a key."""
        short = short_topic(topic)
        tick = short in TICK_TOPICS
        route: tuple[str, int, Any, bool]
        if short in ("master/wave", "slave/wave", "channel/to_master"):
            route = (short, _PLAIN, self._wave_decoder, tick)
        elif short == "channel/to_slave":
            route = (short, _TO_SLAVE, self._wave_decoder, tick)
        elif short == "master/state":
            route = (short, _MASTER_STATE, self._state_decoder, tick)
        elif short == "slave/state":
            route = (short, _SLAVE_STATE, self._state_decoder, tick)
        else:
            route = (short, _FULL, None, tick)
        if len(self._routes) < 4096:  # keys are the rig's few topics; a flood of others is not kept
            self._routes[topic] = route
        return route

    def write(self, topic: str, log_ns: int, data: bytes, attachment: bytes | None) -> bool:
        """One message; False (and counted in ``bad``) if it is not a JSON object. Its publisher's
        counter, if it has one, goes to ``loss`` either way (it arrived).

        The contract's 1 kHz topics take a cheap path with the same outcome: their fields decoded
        into a Struct (:func:`_fields_of`; any other payload takes the full decode), and
        a master state decoded fully only when the Foxglove deriver draws a frame from it."""
        self.received += 1
        route = self._routes.get(topic)
        if route is None:
            route = self._route(topic)
        short, kind, fields_decoder, tick = route
        pub_ns: int | None
        if type(attachment) is bytes and (size := len(attachment)) in (_ATT1_SIZE, _ATT2_SIZE):
            # teleop.shared.runtime.stamps: the stamp(s) and counter, unpacked at once (send_time_ns and put_counter)
            if size == _ATT1_SIZE:
                pub_ns, magic, pub_id, n = ATTACHMENT.unpack(attachment)
            else:
                pub_ns, _origin, magic, pub_id, n = ATTACHMENT_RELAYED.unpack(attachment)
            if pub_ns <= 0:
                pub_ns = None
            if magic == COUNTER_MAGIC:
                last = self._loss_last.get(pub_id)
                if last is not None and n == last + 1:  # the usual: the next one (LossCount.see)
                    self._loss_last[pub_id] = n
                else:
                    self.loss.see(topic, pub_id, n)
        else:
            pub_ns = send_time_ns(attachment)
            c = put_counter(attachment)
            if c is not None:
                self.loss.see(topic, *c)
        if pub_ns is not None and pub_ns > self.newest_ns:
            self.newest_ns = pub_ns
        head: Any = None
        if fields_decoder is not None:
            try:
                head = fields_decoder.decode(data)
            except (msgspec.DecodeError, RecursionError):  # another shape: the full decode judges it
                head = None
        if head is not None:
            if tick:
                seq = head.seq
                if type(seq) is int:  # an integer (not a bool, not a float): the tick's number
                    last_tick = self.last_tick.get(topic)
                    if last_tick is None or seq > last_tick[0]:
                        self._next_tick(topic, seq, pub_ns or log_ns, last_tick)
            t = head.t
            epoch_ns = self.epoch_ns
            if epoch_ns is not None and type(t) is float and -1e9 < t < 1e9:  # _stamp_ns, inline
                stamp_ns = epoch_ns + round(t * 1e9)
                if not -_SKEW_NS <= stamp_ns - log_ns <= _SKEW_NS:
                    stamp_ns = log_ns
            else:
                stamp_ns = self._stamp_ns(t, log_ns)
            self.writer.write(topic, data, stamp_ns, log_ns if pub_ns is None else pub_ns)
            self.counts[topic] += 1
            if kind == _PLAIN:
                return True
            fox = self.foxglove
            if fox.geo is None:
                return True
            if kind == _SLAVE_STATE:
                fox.take_slave_q(head.q)
            elif kind == _TO_SLAVE:
                fox.take_to_slave(t, head.wave)
            elif fox.frame_due(t):  # _MASTER_STATE: decoded fully only for a frame
                self._derive(short, self._decoder.decode(data), data, stamp_ns, log_ns)
            return True
        try:
            obj = self._decoder.decode(data)
        except (msgspec.DecodeError, RecursionError):
            obj = None
        if not isinstance(obj, dict):
            self.bad[topic] += 1
            return False
        if tick:
            self._tick(topic, obj, pub_ns or log_ns)
        elif short == "events":
            self._event(data)
        elif short == "epoch":
            ep = parse_epoch(data)
            if ep is not None:
                self.epoch_ns, self.rate_hz = ep.epoch_ns, ep.rate_hz
        elif short == SCENARIO_KEY:
            self.take_scenario(data, log_ns)
        stamp_ns = self.log_time_ns(obj, log_ns)
        self.writer.write(topic, data, stamp_ns, pub_ns if pub_ns is not None else log_ns)
        self.counts[topic] += 1
        self._derive(short, obj, data, stamp_ns, log_ns)
        return True

    def log_time_ns(self, msg: dict[str, Any], received_ns: int) -> int:
        """The MCAP ``log_time`` of a message taken at ``received_ns``: rig time on the wall clock,
        epoch + t, for a message that carries a rig time ``t`` once the rig's epoch is known (so
        Foxglove's timeline is the rig's, free of the recorder's lag and jitter); the receipt time
        otherwise, or when epoch + t is more than ``RIG_STAMP_SKEW_S`` from it (a wrong ``t``).
        ``publish_time`` is the sender's stamp of the put (its attachment), or the receipt time
        without one (docs/foxglove.md)."""
        return self._stamp_ns(msg.get("t"), received_ns)

    def _stamp_ns(self, t: Any, received_ns: int) -> int:
        """:meth:`log_time_ns` of a message whose ``t`` is this (None if it has none)."""
        epoch_ns = self.epoch_ns
        if epoch_ns is None:
            return received_ns
        if type(t) is not float and (isinstance(t, bool) or not isinstance(t, (int, float))):
            return received_ns
        if not -1e9 < t < 1e9:  # NaN, more than 30 years: not a rig time (and epoch + t could overflow)
            return received_ns
        ns = epoch_ns + round(t * 1e9)
        return ns if -_SKEW_NS <= ns - received_ns <= _SKEW_NS else received_ns

    def _derive(self, short: str, msg: dict[str, Any], data: bytes, stamp_ns: int, received_ns: int) -> None:
        """The Foxglove topics this message adds (:class:`teleop.shared.log.foxglove.LiveDeriver`), written at
        its log time; the rig's scenario, once seen, gives the geometry."""
        if short == SCENARIO_KEY:
            geo = _scene_geometry(data)
            if geo is not None:
                self.foxglove.set_geometry(geo)
            return
        for topic, out in self.foxglove.take(short, msg, stamp_ns):
            self.writer.write(topic, encode(out), stamp_ns, received_ns)
            self.counts[topic] += 1

    def take_scenario(self, data: bytes, log_ns: int) -> bool:
        """The scenario the rig runs (the master's ``teleop/<rig>/scenario``,
        :mod:`teleop.shared.runtime.scenario_topic`):
        the first one seen goes into the log as its provenance — the ``provenance`` metadata (the
        master's fields, plus the recorder's host and version) and the ``scenario.toml`` attachment.
        Returns whether it was taken (False: not a scenario payload, or the log has one already)."""
        from teleop.shared.log.provenance import from_fields, provenance_fields

        if self.scenario_fields is not None:
            return False
        got = parse_scenario_message(data)
        if got is None or "started_ns" not in got[1] or not got[1]["started_ns"].isdigit():
            return False
        toml, fields = got
        own = provenance_fields("teleop record", "", [])
        fields = dict(fields) | {"recorder_host": own["host"], "recorder_teleop_version": own["teleop_version"]}
        self.writer.add_provenance(from_fields(fields, toml, log_ns))
        self.scenario_fields = fields
        return True

    def _tick(self, topic: str, msg: dict[str, Any], sent_ns: int) -> None:
        seq = msg.get("seq")
        if type(seq) is not int:  # not an integer (a bool, a float, missing): no tick number
            return
        last = self.last_tick.get(topic)
        if last is None or seq > last[0]:
            self._next_tick(topic, seq, sent_ns, last)

    def _next_tick(self, topic: str, seq: int, sent_ns: int, last: tuple[int, int] | None) -> None:
        """A tick topic's newest seq; its step is the smallest rise between two that came one after
        the other (1 for waves; for states, round(rate / ``live.state_hz``):
        :meth:`teleop.shared.core.config.LiveCfg.state_every`)."""
        self.last_tick[topic] = (seq, sent_ns)
        if last is not None and seq - last[0] < self.tick_step.get(topic, 1 << 62):
            self.tick_step[topic] = seq - last[0]

    def _event(self, data: bytes) -> None:
        try:
            ev = self._event_decoder.decode(data)
        except (msgspec.DecodeError, RecursionError):
            return
        if ev.event == "stopped":
            self.stopped_seen.add(ev.source)
            if ev.source in ("master", "slave") and math.isfinite(ev.t):
                self.stopped_t[ev.source] = ev.t

    def tail(self, now_ns: int, silent_s: float = SILENT_S) -> None:
        """At the stop: the ticks a site put after the last one that arrived. A site's ``stopped``
        event gives its last tick: the messages due after the last one seen (every tick, or every
        ``step`` ticks, :meth:`_next_tick`) are lost, exactly (no later counter shows such a gap).
        Without it, a tick topic that was silent for ``silent_s`` before the stop while the rig's
        clock ran on went silent with its end unknown (``silent``: the last seq and the ticks due up
        to now, an upper bound)."""
        for topic, (seq, sent_ns) in self.last_tick.items():
            site = short_topic(topic).split("/", 1)[0]
            step = self.tick_step.get(topic, 1)  # a topic put every `step` ticks (states: live.state_hz)
            if site in self.stopped_t and self.rate_hz:
                last = round(self.stopped_t[site] * self.rate_hz) - 1  # the site's last tick
                k = last // step - seq // step
                if k > 0:
                    self.loss.lost[topic] += k
            elif self.epoch_ns is not None and self.rate_hz and now_ns - sent_ns > silent_s * 1e9:
                due = math.floor((now_ns - self.epoch_ns) * 1e-9 * self.rate_hz) - (seq + 1)
                if due > 0:
                    self.silent[topic] = (seq, due)

    def silent_text(self) -> str:
        """``master/state after seq 239 (up to 2527 ticks due)``, comma-separated."""
        return ", ".join(f"{short_topic(t)} after seq {q} (up to {d} ticks due)" for t, (q, d) in self.silent.items())

    def rig_time(self) -> float:
        """Rig time now (s), or 0 before the first epoch announcement."""
        return (time.time_ns() - self.epoch_ns) / 1e9 if self.epoch_ns is not None else 0.0

    def path_problem(self) -> str | None:
        """Whether the file being written is still the one at its path: ``deleted`` (what is written
        goes nowhere), ``moved or replaced`` (it goes to the file under its new name), or None."""
        st = self.writer.file_stat()
        if st.st_nlink == 0:
            return "deleted"
        try:
            cur = os.stat(self.path)
        except OSError:
            return "moved or replaced"
        return None if (cur.st_dev, cur.st_ino) == (st.st_dev, st.st_ino) else "moved or replaced"

    def account(self) -> dict[str, str]:
        """What it received, wrote and lost (the ``recorder`` metadata record; MCAP wants strings)."""
        out = {
            "stopped_ns": str(time.time_ns()),
            "received": str(self.received),
            "written": str(sum(self.counts.values())),
            "bad": str(sum(self.bad.values())),
            "lost": str(self.loss.total),
            "lost_by_topic": json.dumps(self.loss.by_topic()),
            "silent": json.dumps(
                {short_topic(t): {"last_seq": q, "due_up_to": d} for t, (q, d) in self.silent.items()}
            ),
        }
        if self.epoch_ns is not None:
            out["epoch_ns"] = str(self.epoch_ns)
        return out

    def close(self) -> None:
        """Write the account and finish the file."""
        if self.writer.closed:
            return
        try:
            self.writer.add_metadata("recorder", self.account())
        finally:
            self.writer.close()


@dataclass
class RecoverReport:
    messages: int = 0
    channels: int = 0
    chunks: int = 0
    complete: bool = False  # the source's summary was read intact and lists exactly what was recovered
    stopped_at: str = ""  # why reading stopped early (a truncated or corrupt record)
    unknown: str = ""  # what cannot be known about the source, when it is not complete
    writer: str | None = None  # who is writing the source now (it holds the log's lock)
    per_topic: dict[str, int] = field(default_factory=dict)
    last_log_time_ns: int = 0


def recover(src: str | Path, dst: str | Path) -> RecoverReport:
    """Copy every readable record of ``src`` (possibly truncated) into a complete MCAP file ``dst``.
    It is written next to ``dst`` and renamed over it when complete: an existing ``dst`` (even one that
    is ``src`` under another name, a hard link) is untouched until then, and stays so if not a single
    message could be read from a broken ``src`` (UserError), or if another writer is writing ``dst``."""
    busy = log_writer_of(dst)
    if busy is not None:
        raise UserError(f"{dst}: is being written by {busy}; choose another -o")

    def into(part: Path) -> RecoverReport:
        rep = _recover(src, part)
        if rep.messages == 0 and not rep.complete:  # garbage after the magic: keep what dst holds
            why = rep.stopped_at or "no records"
            raise UserError(f"{src}: no message could be recovered ({why}); {dst} not written")
        return rep

    rep = write_replacing(dst, "-o", into)
    rep.writer = log_writer_of(src)
    if rep.writer is not None:
        rep.complete = False
        rep.unknown = f"it is being written now by {rep.writer}: this is what it held so far"
    return rep


def _summary_check(src: str | Path, rep: RecoverReport) -> str:
    """'' if the source's summary is intact (CRC) and its statistics list the messages recovered,
    per channel; otherwise what cannot be known."""
    try:
        with open(src, "rb") as f:
            summary = make_reader(f, validate_crcs=True).get_summary()
    except Exception as e:  # any reader error: the summary cannot be trusted
        return f"its summary cannot be read ({type(e).__name__}); what it held beyond the messages read is unknown"
    if summary is None or summary.statistics is None:
        return "it has no summary: how many messages it held is unknown"
    listed = summary.statistics.message_count
    if listed != rep.messages:
        return f"its summary lists {listed} messages, {rep.messages} could be read"
    return ""


def _recover(src: str | Path, dst: Path) -> RecoverReport:
    rep = RecoverReport()
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    topics: dict[int, str] = {}
    pending_channels: dict[int, Channel] = {}
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        w = Writer(fout, compression=CompressionType.ZSTD)
        w.start(profile=PROFILE, library="teleop recover")
        reader = StreamReader(fin, emit_chunks=True, validate_crcs=True, record_size_limit=1 << 30)

        def handle(rec: Any) -> None:
            if isinstance(rec, Schema):
                if rec.id not in schema_ids:
                    schema_ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel):
                if rec.id in channel_ids:
                    return
                if rec.schema_id != 0 and rec.schema_id not in schema_ids:
                    pending_channels[rec.id] = rec
                    return
                channel_ids[rec.id] = w.register_channel(
                    rec.topic, rec.message_encoding, schema_ids.get(rec.schema_id, 0), rec.metadata
                )
                topics[rec.id] = rec.topic
            elif isinstance(rec, Message):
                if rec.channel_id not in channel_ids and rec.channel_id in pending_channels:
                    handle(pending_channels.pop(rec.channel_id))
                cid = channel_ids.get(rec.channel_id)
                if cid is None:
                    return
                w.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
                rep.messages += 1
                rep.last_log_time_ns = max(rep.last_log_time_ns, rec.log_time)
                topic = topics[rec.channel_id]
                rep.per_topic[topic] = rep.per_topic.get(topic, 0) + 1
            elif isinstance(rec, Metadata):
                w.add_metadata(rec.name, rec.metadata)
            elif isinstance(rec, Attachment):  # the scenario.toml of its provenance
                w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)

        footer_seen = False
        try:
            for rec in reader.records:
                if isinstance(rec, Footer):
                    footer_seen = True
                elif isinstance(rec, Chunk):
                    inner = breakup_chunk(rec, validate_crc=True)  # raises on a corrupt chunk
                    rep.chunks += 1
                    for r in inner:
                        handle(r)
                else:
                    handle(rec)
            rep.complete = footer_seen
            if not footer_seen:
                rep.unknown = "it ends without a footer: whatever its writer wrote after that is unknown"
        except Exception as e:  # a truncated tail: mcap's EndOfFile, zstd's and struct's own errors
            rep.stopped_at = f"{type(e).__name__}: {e}".rstrip(": ")
            rep.unknown = "it is truncated or corrupt there: what came after is unknown"
        rep.channels = len(channel_ids)
        w.finish()
    if rep.complete:
        rep.unknown = _summary_check(src, rep)
        rep.complete = not rep.unknown
    return rep
