"""The recorder (``teleop record``) and log recovery (``teleop recover``).

Recording: one subscriber on ``teleop/<rig>/**`` with a Rust-side ring (64k samples, ~10 s of a 1 kHz
rig; no Python runs on Zenoh's threads, so nothing contends with the writer); the main thread takes
what it holds every 5 ms and writes it to MCAP (:class:`shared.mcaplog.LogWriter`: zstd chunks, one
JSON Schema per topic). ``log_time`` is when the recorder took the message (wall-clock ns, within a
few ms of its arrival), ``publish_time`` the sender's wall clock from the put's attachment
(:mod:`shared.bus`), or ``log_time`` if it has none. Payloads that are not a JSON object are counted
and not written (the file's channels promise JSON). The writer flushes — closes its chunk and writes it out — every
``flush_s`` (0.5 s): a killed recorder loses at most that much, and ``recover`` gets the rest back.

Recovery: an MCAP file whose writer never called ``finish()`` has no summary or footer, but every
chunk it completed is intact. :func:`recover` streams the records (schemas, channels, messages,
metadata) chunk by chunk, stops at the first truncated or corrupt one, and writes a new, complete file.
"""

from __future__ import annotations

import os
import time
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from shared.bus import send_time_ns
from shared.epoch import parse_epoch
from shared.mcaplog import PROFILE, LogWriter
from teleop.errors import UserError, write_replacing

__all__ = ["Recorder", "RecoverReport", "recover"]


class Recorder:
    """Writes what the subscriber's ring holds, from the owner's thread (``pump``)."""

    def __init__(self, path: str | Path, metadata: dict[str, str] | None = None, flush_s: float = 0.5) -> None:
        self.writer = LogWriter(path, metadata=metadata)
        self.path = Path(path)
        self.flush_s = flush_s
        self._next_flush = time.monotonic() + flush_s
        self.counts: Counter[str] = Counter()
        self.bad: Counter[str] = Counter()
        self._decoder = msgspec.json.Decoder()
        self.epoch_ns: int | None = None  # the rig's, once an announcement went by (for rig time)

    def pump(self, samples: Iterable[Any]) -> int:
        """Write these Zenoh samples (log_time: now, as each is taken); flush if due. Returns the
        number written."""
        n = 0
        for sample in samples:
            if self.write(str(sample.key_expr), time.time_ns(), sample.payload.to_bytes(), sample.attachment):
                n += 1
        now = time.monotonic()
        if now >= self._next_flush:
            self.writer.flush()
            self._next_flush = now + self.flush_s
        return n

    def write(self, topic: str, log_ns: int, data: bytes, attachment: Any) -> bool:
        """One message; False (and counted in ``bad``) if it is not a JSON object."""
        try:
            ok = isinstance(self._decoder.decode(data), dict)
        except (msgspec.DecodeError, RecursionError):
            ok = False
        if not ok:
            self.bad[topic] += 1
            return False
        if topic.endswith("/epoch"):
            ep = parse_epoch(data)
            if ep is not None:
                self.epoch_ns = ep.epoch_ns
        pub_ns = send_time_ns(attachment)
        self.writer.write(topic, data, log_ns, pub_ns if pub_ns is not None else log_ns)
        self.counts[topic] += 1
        return True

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

    def close(self) -> None:
        self.writer.close()


@dataclass
class RecoverReport:
    messages: int = 0
    channels: int = 0
    chunks: int = 0
    complete: bool = False  # the source had its footer (nothing was lost)
    stopped_at: str = ""
    per_topic: dict[str, int] = field(default_factory=dict)
    last_log_time_ns: int = 0


def recover(src: str | Path, dst: str | Path) -> RecoverReport:
    """Copy every readable record of ``src`` (possibly truncated) into a complete MCAP file ``dst``.
    It is written next to ``dst`` and renamed over it when complete: an existing ``dst`` (even one that
    is ``src`` under another name, a hard link) is untouched until then, and stays so if not a single
    message could be read from a broken ``src`` (UserError)."""

    def into(part: Path) -> RecoverReport:
        rep = _recover(src, part)
        if rep.messages == 0 and not rep.complete:  # garbage after the magic: keep what dst holds
            why = rep.stopped_at or "no records"
            raise UserError(f"{src}: no message could be recovered ({why}); {dst} not written")
        return rep

    return write_replacing(dst, "-o", into)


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

        try:
            for rec in reader.records:
                if isinstance(rec, Chunk):
                    inner = breakup_chunk(rec, validate_crc=True)  # raises on a corrupt chunk
                    rep.chunks += 1
                    for r in inner:
                        handle(r)
                else:
                    handle(rec)
            rep.complete = True
        except Exception as e:  # a truncated tail: mcap's EndOfFile, zstd's and struct's own errors
            rep.stopped_at = f"{type(e).__name__}: {e}".rstrip(": ")
        rep.channels = len(channel_ids)
        w.finish()
    return rep
