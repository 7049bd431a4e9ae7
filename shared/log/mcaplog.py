"""MCAP logs of the data contract: a thin writer (one JSON Schema and channel per topic), a bulk
writer for whole logs, and readers.

Times are wall-clock ns since the Unix epoch; which time each of ``log_time`` and ``publish_time``
is, the writers' callers decide (:mod:`teleop.shared.log.simlog`, :mod:`teleop.recorder.node`, docs/foxglove.md).

Two writers, one file format:

A log being written is locked (``fcntl.flock``, exclusive, on the open file for as long as the
writer has it): a second writer of the same file — another recorder, ``teleop up``, the simulator —
is refused with :class:`LogBusy` before it changes a byte (the file is opened without truncation and
truncated only once the lock is held). :func:`log_writer_of` says who holds it.

- :class:`LogWriter` writes one message at a time through mcap's ``Writer`` (≈ 10 µs a message):
  what the live recorder needs.
- :class:`BulkWriter` (and :func:`write_bulk`, its one-batch form) writes a log in large batches
  (the offline simulator's): it packs the message records of a chunk with numpy and one
  ``bytes.join``, builds the per-channel message indexes as arrays, and compresses chunks on a second
  thread while the next one is packed. It lays the file out exactly as :class:`LogWriter` would for
  the same messages (same chunks, indexes, statistics and summary), however the messages are split
  into batches, so the two are interchangeable for every reader.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import struct
import zlib
from collections.abc import Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import CompressionType, Writer
from numpy.typing import NDArray

from teleop.shared.core.messages import schema_bytes, schema_for_topic

__all__ = [
    "BulkWriter",
    "LogAttachment",
    "LogBusy",
    "LogWriter",
    "Provenance",
    "iter_json",
    "log_writer_of",
    "read_provenance",
    "read_topics",
    "write_bulk",
]

PROFILE = "teleop"
LIBRARY = "teleop"
MAGIC = b"\x89MCAP0\r\n"


class LogBusy(OSError):
    """The log file is being written by another writer (it holds the file's lock)."""

    def __init__(self, path: Path, holder: str) -> None:
        super().__init__(f"{path}: is being written by {holder}; refusing to write it too")
        self.path = path
        self.holder = holder


def open_locked(path: str | Path) -> IO[bytes]:
    """``path`` opened for writing, empty, and exclusively locked (``flock``) for as long as it is
    open; :class:`LogBusy` — with the file untouched — if another writer holds it."""
    p = Path(path)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_CLOEXEC, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = _lock_holder(os.fstat(fd)) or "another process"
        os.close(fd)
        raise LogBusy(p, holder) from None
    except BaseException:
        os.close(fd)
        raise
    try:
        os.ftruncate(fd, 0)
        return os.fdopen(fd, "wb")
    except BaseException:
        os.close(fd)
        raise


def log_writer_of(path: str | Path) -> str | None:
    """Who writes ``path`` now (a process holding its lock: ``pid N (its command line)``, or
    ``another process``), or None if nobody does (or it does not exist)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return _lock_holder(os.fstat(fd)) or "another process"
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


def _lock_holder(st: os.stat_result) -> str | None:
    """The process holding a write flock on this file, from ``/proc/locks`` (Linux), as ``pid N
    (command line)``; None if it cannot be told."""
    dev = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    with contextlib.suppress(OSError):
        for line in Path("/proc/locks").read_text().splitlines():
            f = line.split()
            if len(f) >= 6 and f[1] == "FLOCK" and f[3] == "WRITE" and f[5] == dev:
                pid = f[4]
                try:
                    cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
                except OSError:
                    return f"pid {pid}"
                return f"pid {pid} ({cmd.strip()})"
    return None


@dataclass(frozen=True)
class LogAttachment:
    """An MCAP attachment: a named file carried inside the log (e.g. ``scenario.toml``)."""

    name: str
    media_type: str
    data: bytes
    log_time_ns: int = 0
    create_time_ns: int = 0

    def record(self) -> Attachment:
        return Attachment(
            create_time=self.create_time_ns,
            log_time=self.log_time_ns,
            name=self.name,
            media_type=self.media_type,
            data=self.data,
        )


PROVENANCE = "provenance"  # the name of the metadata record that says how a log was made


@dataclass(frozen=True)
class Provenance:
    """How a log was made: the ``provenance`` metadata record (strings, as MCAP wants) and the files
    attached to it (the resolved scenario). Written right after the header's ``teleop`` metadata by
    either writer, or later into a live recording (:meth:`LogWriter.add_provenance`)."""

    metadata: dict[str, str]
    attachments: tuple[LogAttachment, ...] = ()


def read_provenance(path: str | Path) -> tuple[dict[str, str], dict[str, LogAttachment]]:
    """The ``provenance`` metadata record of a log ({} if it has none) and its attachments by name,
    read through the summary's indexes (no chunk is decompressed)."""
    meta: dict[str, str] = {}
    atts: dict[str, LogAttachment] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for m in reader.iter_metadata():
            if m.name == PROVENANCE:
                meta = dict(m.metadata)
        for a in reader.iter_attachments():
            atts[a.name] = LogAttachment(a.name, a.media_type, bytes(a.data), a.log_time, a.create_time)
    return meta, atts


def _schema_name(topic: str) -> str:
    """The name of a topic's schema record: its schema's title (``teleop.SiteState``, ``foxglove.Log``)."""
    name: str = schema_for_topic(topic).get("title", "teleop.Json")
    return name


class LogWriter:
    """Writes JSON messages to MCAP, registering each topic's schema on first use."""

    def __init__(
        self,
        path: str | Path,
        chunk_size: int = 1 << 20,
        metadata: dict[str, str] | None = None,
        provenance: Provenance | None = None,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: IO[bytes] = open_locked(self.path)  # closed in close(), which lets go of the lock
        self._w = Writer(self._f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile=PROFILE, library=LIBRARY)
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self.count = 0
        if metadata:
            self._w.add_metadata("teleop", metadata)
        self._closed = False
        if provenance is not None:
            self.add_provenance(provenance)

    def add_provenance(self, provenance: Provenance) -> None:
        """The ``provenance`` metadata record, then its attachments, at this point of the file."""
        self._w.add_metadata(PROVENANCE, provenance.metadata)
        for a in provenance.attachments:
            self._w.add_attachment(a.create_time_ns, a.log_time_ns, a.name, a.media_type, a.data)

    def channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._w.register_schema(name=_schema_name(topic), encoding="jsonschema", data=schema_bytes(topic))
            cid = self._w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            self._channels[topic] = cid
            self._seq[topic] = 0
        return cid

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        """One message; times are MCAP's unsigned 64-bit ns (checked first: the writer would otherwise
        fail halfway through the record and leave the open chunk corrupt)."""
        if not (0 <= log_time_ns < 1 << 64 and 0 <= publish_time_ns < 1 << 64):
            raise ValueError(f"{topic}: times must be in [0, 2^64) ns, got {log_time_ns}, {publish_time_ns}")
        seq = self._seq.get(topic)
        if seq is None:
            self.channel(topic)
            seq = 0
        self._seq[topic] = seq + 1
        self._w.add_message(self._channels[topic], log_time_ns, data, publish_time_ns, seq)
        self.count += 1

    @property
    def closed(self) -> bool:
        return self._closed

    def add_metadata(self, name: str, metadata: dict[str, str]) -> None:
        """A Metadata record (MCAP: name and string pairs), e.g. the recorder's account at its stop."""
        self._w.add_metadata(name, metadata)

    def file_stat(self) -> os.stat_result:
        """The open file's own status (``os.fstat``: which file it is, whatever its path names now)."""
        return os.fstat(self._f.fileno())

    def flush(self) -> None:
        """Close the open chunk and push it to disk: what a crash can lose is bounded by flush cadence."""
        self._w.flush()
        self._f.flush()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._w.finish()
        finally:  # a finish that failed (disk full) still lets go of the file
            self._f.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------- bulk writer

# Message record (MCAP spec, op 0x05) up to its data: opcode, record length, channel_id, sequence,
# log_time, publish_time — 31 bytes, little-endian, unaligned.
_MESSAGE_HEAD = np.dtype(
    [("op", "u1"), ("length", "<u8"), ("channel", "<u2"), ("sequence", "<u4"), ("log", "<u8"), ("publish", "<u8")]
)
_MESSAGE_HEAD_BYTES = 31
assert _MESSAGE_HEAD.itemsize == _MESSAGE_HEAD_BYTES


def _records(*records: Any) -> bytes:
    """Serialise a few non-message records with mcap's own record classes."""
    b = RecordBuilder()
    for r in records:
        r.write(b)
    data: bytes = b.end()
    return data


@dataclass
class _Chunk:
    data: bytes  # the chunk's records, uncompressed
    indexes: list[tuple[int, bytes]]  # (channel id, its Message Index record)
    start_ns: int
    end_ns: int


def _pack_chunk(
    prefix: bytes,
    channel_id: NDArray[np.int64],
    sequence: NDArray[np.int64],
    log: NDArray[np.int64],
    publish: NDArray[np.int64],
    lengths: NDArray[np.int64],
    payloads: Sequence[bytes],
) -> _Chunk:
    """One chunk's records: ``prefix`` (schemas and channels, first chunk only), then each message as
    its 31-byte head (all heads made as one numpy record array) and payload, joined in one call."""
    head = np.empty(lengths.shape[0], dtype=_MESSAGE_HEAD)
    head["op"] = Opcode.MESSAGE
    head["length"] = lengths + (_MESSAGE_HEAD_BYTES - 9)
    head["channel"] = channel_id
    head["sequence"] = sequence
    head["log"] = log
    head["publish"] = publish
    hb = head.tobytes()
    pieces: list[bytes] = [b""] * (2 * lengths.shape[0] + 1)
    pieces[0] = prefix
    pieces[1::2] = [hb[i : i + _MESSAGE_HEAD_BYTES] for i in range(0, len(hb), _MESSAGE_HEAD_BYTES)]
    pieces[2::2] = payloads
    offset = len(prefix) + np.concatenate(([0], np.cumsum(lengths[:-1] + _MESSAGE_HEAD_BYTES)))
    return _Chunk(b"".join(pieces), _message_indexes(channel_id, log, offset), int(log.min()), int(log.max()))


def _message_indexes(
    channel_id: NDArray[np.int64], log: NDArray[np.int64], offset: NDArray[np.int64]
) -> list[tuple[int, bytes]]:
    """(channel id, Message Index record, op 0x07) for each channel of one chunk, in order of first
    appearance in the chunk; each lists (log_time, offset in the uncompressed chunk) of its messages."""
    ids, first = np.unique(channel_id, return_index=True)
    out = []
    for cid in ids[np.argsort(first)].tolist():
        sel = channel_id == cid
        pairs = np.empty((int(sel.sum()), 2), dtype="<u8")
        pairs[:, 0] = log[sel]
        pairs[:, 1] = offset[sel]
        body = pairs.tobytes()
        out.append((cid, struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 2 + 4 + len(body), cid, len(body)) + body))
    return out


def _chunk_ends(record_size: NDArray[np.int64], first_offset: int, chunk_size: int) -> list[int]:
    """Exclusive end index of each chunk under mcap's Writer rule: a chunk is closed right after the
    message that takes its uncompressed size past ``chunk_size`` (the first chunk starts with the
    schema and channel records, ``first_offset`` bytes)."""
    cum = np.cumsum(record_size)
    ends: list[int] = []
    start, base = 0, -first_offset  # size of chunk [start, i] = cum[i] - base
    n = record_size.shape[0]
    while start < n:
        i = int(np.searchsorted(cum, base + chunk_size, side="right"))
        end = min(i + 1, n)
        ends.append(end)
        base = int(cum[end - 1])
        start = end
    return ends


def _compress(data: bytes) -> tuple[bytes, int]:
    # zstandard.compress at its default level, as mcap's Writer does; it releases the GIL.
    return zstandard.compress(data), zlib.crc32(data)


class BulkWriter:
    """A log written in batches of messages: each batch in file order, the batches one after the
    other. It is what :func:`write_bulk` does for one batch; the simulator adds its log in slices of
    ticks so that a long run never holds its whole encoded log in memory.

    Chunks are cut by :class:`LogWriter`'s rule across batches (the messages after the last closed
    chunk are held back for the next batch), sequences and statistics run on across them: how a log
    is split into batches does not change a byte of the file. Memory: the batch being added, at most
    one chunk held back, and one chunk being compressed on a second thread while the next is packed.
    """

    def __init__(
        self,
        path: str | Path,
        topics: Sequence[str],
        chunk_size: int = 1 << 20,
        metadata: dict[str, str] | None = None,
        provenance: Provenance | None = None,
    ) -> None:
        self.topics = list(topics)
        self.chunk_size = chunk_size
        self.count = 0
        self._schemas = [
            Schema(id=i + 1, name=_schema_name(t), encoding="jsonschema", data=schema_bytes(t))
            for i, t in enumerate(self.topics)
        ]
        self._channels = [
            Channel(id=i + 1, topic=t, message_encoding="json", schema_id=i + 1, metadata={})
            for i, t in enumerate(self.topics)
        ]
        # Writer registers schema then channel for each topic; they open the first chunk.
        self._first_records = _records(*(r for pair in zip(self._schemas, self._channels, strict=True) for r in pair))
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._next_seq = np.zeros(len(self.topics), dtype=np.int64)
        self._counts: dict[int, int] = {}  # channel id → messages, in order of each channel's first message
        self._t_min = self._t_max = -1
        self._chunks_started = False
        empty = np.zeros(0, dtype=np.int64)
        # Messages after the last closed chunk: channel id, sequence, log, publish, length; payloads.
        self._held: tuple[NDArray[np.int64], ...] = (empty,) * 5
        self._held_payloads: list[bytes] = []
        self._pending: tuple[_Chunk, Future[tuple[bytes, int]]] | None = None
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        self._f: IO[bytes] = open_locked(p)  # closed in close()
        self._pool = ThreadPoolExecutor(max_workers=1)
        self._closed = False
        self._f.write(MAGIC)
        self._f.write(_records(Header(profile=PROFILE, library=LIBRARY)))
        if metadata:
            rec = _records(Metadata(name="teleop", metadata=metadata))
            self._metadata_indexes.append(MetadataIndex(offset=self._f.tell(), length=len(rec), name="teleop"))
            self._f.write(rec)
        if provenance is not None:
            self._write_provenance(provenance)

    def _write_provenance(self, provenance: Provenance) -> None:
        """As :meth:`LogWriter.add_provenance` lays it out: the metadata record, then each attachment."""
        rec = _records(Metadata(name=PROVENANCE, metadata=provenance.metadata))
        self._metadata_indexes.append(MetadataIndex(offset=self._f.tell(), length=len(rec), name=PROVENANCE))
        self._f.write(rec)
        for a in provenance.attachments:
            rec = _records(a.record())
            self._attachment_indexes.append(
                AttachmentIndex(
                    offset=self._f.tell(),
                    length=len(rec),
                    log_time=a.log_time_ns,
                    create_time=a.create_time_ns,
                    data_size=len(a.data),
                    name=a.name,
                    media_type=a.media_type,
                )
            )
            self._f.write(rec)

    def add(
        self,
        channel: NDArray[np.integer[Any]],
        log_time_ns: NDArray[np.integer[Any]],
        publish_time_ns: NDArray[np.integer[Any]],
        payloads: Sequence[bytes],
    ) -> None:
        """Messages next in the file: message i goes to ``topics[channel[i]]`` with its times and
        ``payloads[i]``."""
        ch, log, pub = _check_batch(len(self.topics), channel, log_time_ns, publish_time_ns, payloads)
        n = len(payloads)
        if n == 0:
            return
        sequence = np.empty(n, dtype=np.int64)
        for c in range(len(self.topics)):
            idx = np.flatnonzero(ch == c)
            sequence[idx] = self._next_seq[c] + np.arange(idx.shape[0])
            self._next_seq[c] += idx.shape[0]
        ids, first, counts = np.unique(ch + 1, return_index=True, return_counts=True)
        for i in np.argsort(first).tolist():
            cid = int(ids[i])
            self._counts[cid] = self._counts.get(cid, 0) + int(counts[i])
        lo_t, hi_t = int(log.min()), int(log.max())
        self._t_min = lo_t if self._t_min < 0 else min(self._t_min, lo_t)
        self._t_max = max(self._t_max, hi_t)
        self.count += n

        lengths = np.fromiter(map(len, payloads), dtype=np.int64, count=n)
        cols = [np.concatenate((h, x)) for h, x in zip(self._held, (ch + 1, sequence, log, pub, lengths), strict=True)]
        held_payloads = self._held_payloads + list(payloads) if self._held_payloads else payloads
        record_size = cols[4] + _MESSAGE_HEAD_BYTES
        prefix = 0 if self._chunks_started else len(self._first_records)
        lo = 0
        for hi in _chunk_ends(record_size, prefix, self.chunk_size):
            size = int(record_size[lo:hi].sum()) + (prefix if lo == 0 else 0)
            if size <= self.chunk_size:  # still open: the next batch's messages join it
                break
            self._emit_chunk([c[lo:hi] for c in cols], held_payloads[lo:hi])
            lo = hi
        self._held = tuple(c[lo:] for c in cols)
        self._held_payloads = list(held_payloads[lo:])

    def _emit_chunk(self, cols: list[NDArray[np.int64]], payloads: Sequence[bytes]) -> None:
        """Pack a chunk and hand it to the compressing thread; write the one before it."""
        channel_id, sequence, log, publish, lengths = cols
        prefix = b"" if self._chunks_started else self._first_records
        chunk = _pack_chunk(prefix, channel_id, sequence, log, publish, lengths, payloads)
        self._chunks_started = True
        fut = self._pool.submit(_compress, chunk.data)
        if self._pending is not None:
            self._write_chunk(self._pending[0], *self._pending[1].result())
        self._pending = (chunk, fut)

    def _write_chunk(self, chunk: _Chunk, compressed: bytes, crc: int) -> None:
        """Chunk record (op 0x06), then its message indexes; note its Chunk Index."""
        f = self._f
        start = f.tell()
        f.write(
            struct.pack(
                "<BQQQQII",
                Opcode.CHUNK,
                8 + 8 + 8 + 4 + 4 + 4 + 8 + len(compressed),
                chunk.start_ns,
                chunk.end_ns,
                len(chunk.data),
                crc,
                4,
            )
        )
        f.write(b"zstd" + struct.pack("<Q", len(compressed)))
        f.write(compressed)
        chunk_length = f.tell() - start
        offsets: dict[int, int] = {}
        pos = f.tell()
        for cid, rec in chunk.indexes:
            offsets[cid] = pos
            pos += len(rec)
        f.write(b"".join(rec for _, rec in chunk.indexes))
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=chunk.start_ns,
                message_end_time=chunk.end_ns,
                chunk_start_offset=start,
                chunk_length=chunk_length,
                message_index_offsets=offsets,
                message_index_length=pos - start - chunk_length,
                compression="zstd",
                compressed_size=len(compressed),
                uncompressed_size=len(chunk.data),
            )
        )

    def close(self) -> int:
        """Close the last chunk, write the summary and footer; returns the number of messages."""
        if self._closed:
            return self.count
        self._closed = True
        try:
            if self._held_payloads:
                self._emit_chunk(list(self._held), self._held_payloads)
            if self._pending is not None:
                self._write_chunk(self._pending[0], *self._pending[1].result())
            self._f.write(_records(DataEnd(data_section_crc=0)))
            stats = Statistics(
                message_count=self.count,
                schema_count=len(self._schemas),
                channel_count=len(self._channels),
                attachment_count=len(self._attachment_indexes),
                metadata_count=len(self._metadata_indexes),
                chunk_count=len(self._chunk_indexes),
                message_start_time=max(self._t_min, 0),
                message_end_time=max(self._t_max, 0),
                channel_message_counts=dict(self._counts),
            )
            _write_summary(
                self._f,
                self._schemas,
                self._channels,
                stats,
                self._chunk_indexes,
                self._metadata_indexes,
                self._attachment_indexes,
            )
        finally:
            self._pool.shutdown()
            self._f.close()
        return self.count

    def __enter__(self) -> BulkWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        if exc[0] is None:
            self.close()
        else:  # an error part-way: no summary over a log that is not whole
            self._closed = True
            self._pool.shutdown(cancel_futures=True)
            self._f.close()


def write_bulk(
    path: str | Path,
    topics: Sequence[str],
    channel: NDArray[np.integer[Any]],
    log_time_ns: NDArray[np.integer[Any]],
    publish_time_ns: NDArray[np.integer[Any]],
    payloads: Sequence[bytes],
    chunk_size: int = 1 << 20,
    metadata: dict[str, str] | None = None,
    provenance: Provenance | None = None,
) -> int:
    """Write a whole log in one go; returns the number of messages.

    Message i goes to ``topics[channel[i]]`` with its times and ``payloads[i]``, in the given order
    (the file order; give it in log-time order). The file is the one :class:`LogWriter` writes
    after registering ``topics`` in order and writing the same messages: one JSON Schema and channel
    per topic (ids 1, 2, … in ``topics`` order), per-topic sequence numbers from 0, zstd chunks of
    ``chunk_size`` uncompressed bytes with their message indexes, then the summary (schemas,
    channels, statistics, chunk, attachment and metadata indexes, summary offsets) and footer.
    """
    _check_batch(len(topics), channel, log_time_ns, publish_time_ns, payloads)  # before the file is opened
    with BulkWriter(path, topics, chunk_size=chunk_size, metadata=metadata, provenance=provenance) as w:
        w.add(channel, log_time_ns, publish_time_ns, payloads)
    return w.count


def _check_batch(
    n_topics: int,
    channel: NDArray[np.integer[Any]],
    log_time_ns: NDArray[np.integer[Any]],
    publish_time_ns: NDArray[np.integer[Any]],
    payloads: Sequence[bytes],
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """ValueError unless the columns have one entry per message, channels index ``topics`` and times
    are non-negative; the columns as int64."""
    ch = np.asarray(channel, dtype=np.int64)
    log = np.asarray(log_time_ns, dtype=np.int64)
    pub = np.asarray(publish_time_ns, dtype=np.int64)
    n = len(payloads)
    if not (ch.shape == log.shape == pub.shape == (n,)):
        raise ValueError("channel, log_time_ns, publish_time_ns and payloads must have one entry per message")
    if n and (ch.min() < 0 or ch.max() >= n_topics):
        raise ValueError("channel: index outside topics")
    if n and (log.min() < 0 or pub.min() < 0):
        raise ValueError("times must be non-negative nanoseconds")
    return ch, log, pub


def _write_summary(
    f: IO[bytes],
    schemas: list[Schema],
    channels: list[Channel],
    stats: Statistics,
    chunk_indexes: list[ChunkIndex],
    metadata_indexes: list[MetadataIndex],
    attachment_indexes: list[AttachmentIndex] | None = None,
) -> None:
    """Summary section (grouped by opcode, as mcap's Writer.finish orders it), summary offsets,
    footer with the summary CRC, trailing magic."""
    summary_start = f.tell()
    groups: list[tuple[int, list[Any]]] = [
        (Opcode.SCHEMA, list(schemas)),
        (Opcode.CHANNEL, list(channels)),
        (Opcode.STATISTICS, [stats]),
        (Opcode.CHUNK_INDEX, list(chunk_indexes)),
        (Opcode.ATTACHMENT_INDEX, list(attachment_indexes or [])),
        (Opcode.METADATA_INDEX, list(metadata_indexes)),
    ]
    body = b""
    offsets = []
    for opcode, records in groups:
        data = _records(*records)
        offsets.append(
            SummaryOffset(group_opcode=opcode, group_start=summary_start + len(body), group_length=len(data))
        )
        body += data
    summary_offset_start = summary_start + len(body)
    body += _records(*offsets)
    crc = zlib.crc32(body)
    crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start), crc)
    f.write(body)
    f.write(_records(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc)))
    f.write(MAGIC)


# ---------------------------------------------------------------- readers


def iter_json(path: str | Path, topics: list[str] | None = None) -> Iterator[tuple[str, int, int, dict[str, Any]]]:
    """(topic, log_time_ns, publish_time_ns, payload) in log-time order, read with the mcap reader."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _schema, channel, message in reader.iter_messages(topics=topics):
            yield channel.topic, message.log_time, message.publish_time, json.loads(message.data)


def read_topics(path: str | Path, topics: list[str] | None = None) -> dict[str, list[dict[str, Any]]]:
    """All payloads per topic (in log-time order)."""
    out: dict[str, list[dict[str, Any]]] = {}
    for topic, _lt, _pt, msg in iter_json(path, topics):
        out.setdefault(topic, []).append(msg)
    return out
