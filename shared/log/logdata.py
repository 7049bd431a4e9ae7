"""Load an MCAP log of the data contract (docs/contract.md) into numpy arrays.

One :class:`Stream` per topic: the messages in log-time order, each JSON field a column — numbers
become a 1-D array (a missing value is NaN), lists of numbers of one length a 2-D array (one row per
message), anything else an object array. Topics ``teleop/<rig>/<name>`` are grouped by rig
(:meth:`LogData.rig`), so any rig name works: ``sim`` for the simulator, ``demo`` or others live.

Every problem reading the file (missing, not MCAP, truncated, corrupt chunk) is one
:class:`teleop.shared.core.errors.UserError`.

Messages on the contract's topics that do not match it (:func:`contract_mask`: a field of the
topic's message (its Struct, :func:`teleop.shared.core.messages.field_kinds`) of the wrong kind, a
non-finite number, a vector of another length than the topic's usual one, or missing where most
messages of the topic have it — anyone can put on an open bus) are kept out of the columns and
counted in :attr:`Stream.invalid`, so the analysis of the real data does not see them.
The log itself keeps them: it is evidence.
"""

from __future__ import annotations

import contextlib
import errno
import struct
import sys
import zlib
from array import array
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import msgspec
import numpy as np
from numpy.typing import NDArray

from teleop.shared.core.errors import UserError
from teleop.shared.core.messages import CONTROL_MESSAGES, RelayedWave, SiteState, WavePacket, field_kinds
from teleop.shared.core.numbers import finite_float

__all__ = [
    "CONTRACT_TOPICS",
    "WAVE_TOPICS",
    "LogData",
    "RigLog",
    "Stream",
    "aligned_positions",
    "contract_mask",
    "load_log",
    "split_topic",
]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

# The control-path topics of the contract, by their message (teleop.shared.core.messages).
WAVE_TOPICS = tuple(n for n, s in CONTROL_MESSAGES.items() if s in (WavePacket, RelayedWave))
STATE_TOPICS = tuple(n for n, s in CONTROL_MESSAGES.items() if s is SiteState)
CONTRACT_TOPICS = tuple(CONTROL_MESSAGES)
RUNTIME_TOPICS = ("epoch", "channel/set", "channel/settings", "operator", "events")
_KNOWN = (*CONTRACT_TOPICS, *RUNTIME_TOPICS)


def split_topic(topic: str) -> tuple[str, str] | None:
    """``teleop/<rig>/<name>`` → (rig, name) for the names of the contract, else None."""
    parts = topic.split("/", 2)
    if len(parts) != 3 or parts[0] != "teleop" or not parts[1]:
        return None
    if parts[2] in _KNOWN or parts[2].startswith("alive/"):
        return parts[1], parts[2]
    return None


@dataclass(frozen=True)
class Stream:
    """The messages of one topic, in log-time order, as columns."""

    topic: str
    log_time_ns: I64
    publish_time_ns: I64
    columns: dict[str, NDArray[Any]]
    bad: int = 0  # messages that were not a JSON object
    invalid: int = 0  # JSON objects that do not match the contract, kept out of the columns (as are bad ones)

    def __len__(self) -> int:
        return int(self.log_time_ns.shape[0])

    def has(self, name: str) -> bool:
        return name in self.columns

    def __getitem__(self, name: str) -> NDArray[Any]:
        return self.columns[name]

    def num(self, name: str) -> F64:
        """A numeric column as float (NaN where missing or not a number: any JSON object can be on the
        bus, so a log may hold odd values); KeyError if the field never occurs."""
        a = self.columns[name]
        if a.dtype != object:
            return np.asarray(a, dtype=np.float64)
        return np.array([_as_float(v) for v in a], dtype=np.float64)

    def vec(self, name: str) -> F64:
        """A vector column as a 2-D float array (one row per message); a row that is not a list of
        numbers of the column's usual length is NaN."""
        a = self.columns[name]
        if a.dtype != object:
            f = np.asarray(a, dtype=np.float64)
            return f[:, None] if f.ndim == 1 else f
        rows = [[_as_float(x) for x in v] if isinstance(v, list) else [_as_float(v)] for v in a]
        width = Counter(len(r) for r in rows).most_common(1)[0][0] if rows else 1
        return np.array([r if len(r) == width else [np.nan] * width for r in rows], dtype=np.float64)

    @property
    def t(self) -> F64:
        """Rig time of each message (the payload's ``t``), seconds."""
        return self.num("t")

    @property
    def log_time_s(self) -> F64:
        return self.log_time_ns.astype(np.float64) * 1e-9


@dataclass(frozen=True)
class RigLog:
    """The contract topics of one rig, by short name (``master/state``...)."""

    name: str
    streams: dict[str, Stream]

    def get(self, short: str) -> Stream | None:
        s = self.streams.get(short)
        return s if s is not None and len(s) else None


@dataclass(frozen=True)
class LogData:
    path: Path
    size_bytes: int
    metadata: dict[str, dict[str, str]]
    streams: dict[str, Stream]  # every topic read, by full topic name
    message_counts: dict[str, int] = field(default_factory=dict)
    attachments: dict[str, tuple[str, int]] = field(default_factory=dict)  # name → (media type, bytes)

    @property
    def rigs(self) -> list[str]:
        """Rig names that have at least one topic of the data contract, sorted."""
        out = {r[0] for r in map(split_topic, self.streams) if r is not None and r[1] in CONTRACT_TOPICS}
        return sorted(out)

    def rig(self, name: str) -> RigLog:
        streams = {}
        for topic, s in self.streams.items():
            sp = split_topic(topic)
            if sp is not None and sp[0] == name:
                streams[sp[1]] = s
        return RigLog(name=name, streams=streams)

    def select_rigs(self, rig: str | None) -> list[RigLog]:
        """All rigs, or the one asked for (UserError naming the ones present if it is not there)."""
        names = self.rigs
        if rig is None:
            return [self.rig(n) for n in names]
        if rig not in names:
            have = ", ".join(names) if names else "none"
            raise UserError(f"{self.path}: no rig {rig!r} in this log (rigs: {have})")
        return [self.rig(rig)]

    @property
    def span_ns(self) -> tuple[int, int] | None:
        """(first, last) log time over all topics, or None for an empty log."""
        firsts = [int(s.log_time_ns[0]) for s in self.streams.values() if len(s)]
        lasts = [int(s.log_time_ns[-1]) for s in self.streams.values() if len(s)]
        return (min(firsts), max(lasts)) if firsts else None


def _mcap_errors() -> tuple[type[BaseException], ...]:
    from mcap.exceptions import McapError

    errs: list[type[BaseException]] = [
        McapError,
        struct.error,
        EOFError,
        ValueError,
        KeyError,
        IndexError,
        OverflowError,
        UnicodeDecodeError,
    ]
    try:
        import zstandard

        errs.append(zstandard.ZstdError)
    except ImportError:  # pragma: no cover - zstandard is a dependency
        pass
    return tuple(errs)


def load_log(
    path: str | Path, topics: Iterable[str] | None = None, progress: Callable[[int, int], None] | None = None
) -> LogData:
    """Read a log (all topics, or only ``topics``) into columns; UserError for any unreadable file.
    ``progress(done, total)``: called after each chunk with the chunks read so far and their number."""
    from mcap.reader import make_reader

    p = Path(path)
    if p.is_dir():
        raise UserError(f"{p}: is a directory, not an MCAP file")
    if not p.is_file():
        raise UserError(f"{p}: no such file")
    wanted = list(topics) if topics is not None else None
    raw: dict[str, _TopicColumns] = {}
    meta: dict[str, dict[str, str]] = {}
    counts: dict[str, int] = {}
    atts: dict[str, tuple[str, int]] = {}
    try:
        with open(p, "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            for topic, log_time, publish_time, data in _file_order(f, reader, wanted, progress):
                cols = raw.get(topic)
                if cols is None:
                    cols = raw[topic] = _TopicColumns(topic)
                cols.add(log_time, publish_time, data)
            summary = reader.get_summary()
            if summary is not None:
                by_id = {cid: ch.topic for cid, ch in summary.channels.items()}
                for ch_topic in by_id.values():  # a topic with no messages is still listed
                    if (wanted is None or ch_topic in wanted) and ch_topic not in raw:
                        raw[ch_topic] = _TopicColumns(ch_topic)
                if summary.statistics is not None:
                    for cid, n in summary.statistics.channel_message_counts.items():
                        if cid in by_id:
                            counts[by_id[cid]] = n
                for a in summary.attachment_indexes:
                    atts[a.name] = (a.media_type, a.data_size)
            for m in reader.iter_metadata():
                meta[m.name] = dict(m.metadata)
    except OSError as e:
        if e.errno == errno.EINVAL and _is_mcap(p):  # a seek before the start: the file ends after its magic
            raise UserError(f"{p}: not a readable MCAP file (truncated after its first bytes)") from None
        raise UserError(f"{p}: cannot read: {e.strerror or e}") from None
    except _mcap_errors() as e:
        reason = (str(e) or type(e).__name__).splitlines()[0][:120]
        hint = (
            f"; if a recorder is still writing it, its summary comes at the recorder's stop; if its writer was "
            f"killed, try: teleop recover {p} -o FIXED.mcap"
            if _is_mcap(p)
            else ""
        )
        raise UserError(f"{p}: not a readable MCAP file (truncated or corrupt): {reason}{hint}") from None
    streams = {}
    for topic in list(raw):
        streams[topic] = raw.pop(topic).stream()  # each topic's builder freed once it is a Stream
    return LogData(
        path=p, size_bytes=p.stat().st_size, metadata=meta, streams=streams, message_counts=counts, attachments=atts
    )


def _file_order(
    f: BinaryIO, reader: Any, wanted: list[str] | None, progress: Callable[[int, int], None] | None = None
) -> Iterator[tuple[str, int, int, bytes]]:
    """(topic, log_time, publish_time, data) of each message in file order, one chunk in memory at a
    time. File order, not a merged log-time order: twice as fast, and each topic is sorted afterwards.
    Not mcap's own ``iter_messages(log_time_order=False)``: in mcap 1.6 it decompresses every chunk of
    the file before it yields the first message (an hour at 1 kHz: > 11 GB)."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk

    summary = reader.get_summary()
    if summary is None or not summary.chunk_indexes:  # no index: mcap reads the file linearly
        for _schema, channel, m in reader.iter_messages(topics=wanted, log_time_order=False):
            yield channel.topic, m.log_time, m.publish_time, m.data
        return
    topic_of = {cid: ch.topic for cid, ch in summary.channels.items() if wanted is None or ch.topic in wanted}
    n_chunks = len(summary.chunk_indexes)
    for i, index in enumerate(sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)):
        if progress is not None:
            progress(i, n_chunks)
        if wanted is not None and index.message_index_offsets and not topic_of.keys() & index.message_index_offsets:
            continue  # none of the wanted topics in this chunk (a file without message indexes: read it)
        f.seek(index.chunk_start_offset + 1 + 8)  # past the record's opcode and length
        for cid, log_time, publish_time, data in _chunk_messages(Chunk.read(ReadDataStream(f))):
            topic = topic_of.get(cid)
            if topic is not None:
                yield topic, log_time, publish_time, data
            elif wanted is None:
                raise KeyError(f"message on channel {cid}, which the summary does not list")


_RECORD_HEAD = struct.Struct("<BQ")  # opcode, record length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_OP_MESSAGE = 0x05


def _chunk_messages(chunk: Any) -> Iterator[tuple[int, int, int, bytes]]:
    """(channel id, log_time, publish_time, data) of the Message records of one chunk, its CRC
    checked. The records are read straight from the chunk's bytes (MCAP spec: opcode, u64 length,
    body; a Message body is u16 channel, u32 sequence, u64 log and publish times, then the data):
    mcap's ``breakup_chunk`` builds a Python object per record, which was 70 % of reading a log. A
    compression other than zstd or none goes through mcap's own reader."""
    from mcap.exceptions import McapError
    from mcap.records import Message
    from mcap.stream_reader import breakup_chunk

    if chunk.compression not in ("zstd", ""):
        for rec in breakup_chunk(chunk, validate_crc=True):
            if isinstance(rec, Message):
                yield rec.channel_id, rec.log_time, rec.publish_time, rec.data
        return
    if chunk.compression == "zstd":
        import zstandard

        data = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    else:
        data = chunk.data
    if len(data) != chunk.uncompressed_size:
        raise McapError(f"chunk holds {len(data)} bytes, its record says {chunk.uncompressed_size}")
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise McapError("chunk CRC mismatch")
    view = memoryview(data)
    pos, end = 0, len(data)
    head, msg = _RECORD_HEAD.unpack_from, _MESSAGE_HEAD.unpack_from
    while pos < end:
        op, length = head(data, pos)
        body = pos + 9
        pos = body + length
        if pos > end:
            raise McapError("a record runs past the end of its chunk")
        if op == _OP_MESSAGE:
            if length < 22:
                raise McapError("a message record shorter than its header")
            cid, _seq, log_time, publish_time = msg(data, body)
            yield cid, log_time, publish_time, bytes(view[body + 22 : pos])


def _is_mcap(p: Path) -> bool:
    with open(p, "rb") as f:
        return f.read(8) == b"\x89MCAP0\r\n"


_decoder = msgspec.json.Decoder()


def _ns(stamps: array[int]) -> NDArray[np.int64]:
    """MCAP times (uint64) as int64 ns; a forged time past 2^63 (year 2262) is clamped, not an error."""
    u = np.frombuffer(stamps, dtype=np.uint64) if len(stamps) else np.zeros(0, dtype=np.uint64)
    return np.minimum(u, np.uint64(2**63 - 1)).astype(np.int64)


BATCH_MESSAGES = 1 << 15  # payloads decoded at a time: a long log is never all Python objects at once


class _TopicColumns:
    """One topic's messages turned into columns a batch at a time, as they are read: the raw
    payloads of a batch are decoded and made columns (:func:`_column`), then dropped, so memory holds
    the columns (numpy arrays, tens of bytes a message) rather than every payload and its dict. The
    batches are joined by :func:`_join` and sorted by log time at the end; the result is the one a
    single batch of the whole topic gives."""

    def __init__(self, topic: str, batch: int = BATCH_MESSAGES) -> None:
        self.topic = topic
        self.batch = batch
        self.log_time = array("Q")  # MCAP times are uint64
        self.publish_time = array("Q")
        self.pending: list[bytes] = []
        self.parts: list[tuple[int, dict[str, NDArray[Any]]]] = []  # (messages, columns) per batch
        self.bad = 0

    def add(self, log_time: int, publish_time: int, data: bytes) -> None:
        self.log_time.append(log_time)
        self.publish_time.append(publish_time)
        self.pending.append(data)
        if len(self.pending) >= self.batch:
            self._flush()

    def _flush(self) -> None:
        if not self.pending:
            return
        data, self.pending = self.pending, []
        joined = b"[" + b",".join(data) + b"]"
        bools = b"true" in joined or b"false" in joined  # rare in a log: then the columns are scanned for them
        try:  # one decode call for the batch; message by message only if some payload is bad
            decoded: list[Any] = _decoder.decode(joined)
            if len(decoded) != len(data):  # a payload holding "1,2" would split into two
                raise msgspec.DecodeError("payload count mismatch")
        except (msgspec.DecodeError, RecursionError):
            decoded = [_decode_one(d) for d in data]
        del data, joined
        bad = sum(1 for m in decoded if not isinstance(m, dict))
        self.bad += bad
        msgs: list[dict[str, Any]] = [m if isinstance(m, dict) else {} for m in decoded] if bad else decoded
        keys: dict[str, None] = {}
        for m in msgs[:1] + msgs[-1:]:
            keys.update(dict.fromkeys(m))
        if len(msgs) > 2:  # a field may be absent at both ends; look everywhere only if the ends disagree
            first = set(msgs[0])
            if any(set(m) != first for m in msgs):
                for m in msgs:
                    keys.update(dict.fromkeys(m))
        self.parts.append((len(msgs), {k: _column([m.get(k) for m in msgs], bools) for k in keys}))

    def stream(self) -> Stream:
        self._flush()
        lt = _ns(self.log_time)
        pt = _ns(self.publish_time)
        self.log_time = self.publish_time = array("Q")
        # A recorder's log is in log-time order already: then no sorted copy of every column.
        order = None if lt.size < 2 or bool(np.all(lt[1:] >= lt[:-1])) else np.argsort(lt, kind="stable")
        keys: dict[str, None] = {}
        for _n, cols in self.parts:
            keys.update(dict.fromkeys(cols))
        columns: dict[str, NDArray[Any]] = {}
        for k in keys:  # column by column, each batch's piece freed once joined: peak ≈ the result + one column
            col = _join([(n, cols.pop(k, None)) for n, cols in self.parts])
            columns[k] = col if order is None else col[order]
        self.parts = []
        lt = lt if order is None else lt[order]
        pt = pt if order is None else pt[order]
        sp = split_topic(self.topic)
        kinds = field_kinds(sp[1]) if sp is not None else {}
        invalid = 0
        if kinds and lt.size:
            ok = contract_mask(kinds, columns, int(lt.size))
            removed = int(lt.size - ok.sum())
            invalid = max(0, removed - self.bad)  # the non-JSON ones (no field at all) go too, counted as bad
            if removed:
                lt, pt = lt[ok], pt[ok]
                columns = {k: _retyped(col[ok], kinds.get(k)) for k, col in columns.items()}
        return Stream(
            topic=self.topic, log_time_ns=lt, publish_time_ns=pt, columns=columns, bad=self.bad, invalid=invalid
        )


def contract_mask(kinds: dict[str, str], columns: dict[str, NDArray[Any]], n: int) -> NDArray[np.bool_]:
    """Which of a topic's ``n`` messages (as columns) match the contract's ``kinds``
    (:func:`teleop.shared.core.messages.field_kinds`): every field of the schema that more than half of them
    carry must be there, and every field that is there must be of its kind — a finite number, an
    int, a list of finite numbers of the length most of the topic's lists have, a string. Messages
    that are not a JSON object (``Stream.bad``, all fields missing) fail where fields are required.
    Vectorised: a clean column costs one ``isfinite``; only object columns are looked at row by row."""
    ok = np.ones(n, dtype=bool)
    for name, kind in kinds.items():
        col = columns.get(name)
        if col is None:
            continue
        present = _present(col)
        good = _of_kind(col, kind) & present
        ok &= good if 2 * int(present.sum()) > n else (good | ~present)
    return ok


def _present(col: NDArray[Any]) -> NDArray[np.bool_]:
    if col.dtype == object:
        return np.array([v is not None for v in col], dtype=bool)
    if col.dtype.kind == "f" and col.ndim == 1:
        return ~np.isnan(col)  # JSON has no NaN: a NaN here stands for a missing value
    return np.ones(col.shape[0], dtype=bool)


def _of_kind(col: NDArray[Any], kind: str) -> NDArray[np.bool_]:
    """Per row: the value is of the contract's ``kind`` (vectors: and of the column's usual length)."""
    n = col.shape[0]
    if col.dtype != object:
        if kind == "string":
            return np.zeros(n, dtype=bool)
        if kind == "vector":
            return np.isfinite(col).all(axis=1) if col.ndim == 2 else np.zeros(n, dtype=bool)
        if col.ndim != 1:
            return np.zeros(n, dtype=bool)
        if kind == "integer" and col.dtype.kind == "f":
            return np.isfinite(col) & (col == np.floor(col)) & (np.abs(col) < 2.0**63)
        return np.isfinite(col) if col.dtype.kind == "f" else np.ones(n, dtype=bool)
    values = col.tolist()
    if kind == "string":
        return np.array([type(v) is str for v in values], dtype=bool)
    if kind == "integer":
        return np.array([type(v) is int and -(2**63) <= v < 2**63 for v in values], dtype=bool)
    if kind == "number":
        return np.array([_finite_number(v) for v in values], dtype=bool)
    lists = [type(v) is list and all(_finite_number(x) for x in v) for v in values]
    lengths = Counter(len(v) for v, good in zip(values, lists, strict=True) if good)
    width = lengths.most_common(1)[0][0] if lengths else -1
    return np.array([good and len(v) == width for v, good in zip(values, lists, strict=True)], dtype=bool)


def _finite_number(v: Any) -> bool:
    return type(v) in (int, float) and finite_float(v) is not None


def _retyped(col: NDArray[Any], kind: str | None) -> NDArray[Any]:
    """A column with rows taken out, typed again as :func:`_column` would type what is left (an
    object or float column may have been so only because of the rows that went)."""
    if col.dtype == object:
        return _column(col.tolist())
    if kind == "integer" and col.dtype.kind == "f" and col.ndim == 1 and np.all(np.isfinite(col)):
        return col.astype(np.int64)
    return col


def _columns(topic: str, log_time: list[int], publish_time: list[int], data: list[bytes], batch: int = 0) -> Stream:
    """A topic's messages (in any order) as a :class:`Stream`; ``batch`` > 0 decodes that many at a time."""
    tc = _TopicColumns(topic, batch or max(len(data), 1))
    for lt, pt, d in zip(log_time, publish_time, data, strict=True):
        tc.add(lt, pt, d)
    return tc.stream()


def _join(pieces: list[tuple[int, NDArray[Any] | None]]) -> NDArray[Any]:
    """One column from its batches' columns (None: the field was in no message of that batch), typed
    as :func:`_column` types the values of all batches together: int64 if every value is an int,
    float with NaN for missing if every value is a number, a 2-D float array if every row is a number
    list of one width, object otherwise. In an object column made of batches of different types the
    numbers of a numeric batch are its floats (a missing one None), which is how ``Stream.num`` and
    ``Stream.vec`` read every number anyway."""
    if len(pieces) == 1 and pieces[0][1] is not None:
        return pieces[0][1]
    arrays = [a for _n, a in pieces if a is not None]
    missing = len(arrays) < len(pieces)
    if all(a.dtype.kind == "i" and a.ndim == 1 for a in arrays) and not missing:
        return np.concatenate(arrays)
    if all(a.dtype.kind in "if" and a.ndim == 1 for a in arrays):
        return np.concatenate([np.full(n, np.nan) if a is None else a.astype(np.float64) for n, a in pieces])
    if not missing and len({a.shape[1:] for a in arrays}) == 1 and all(a.dtype.kind == "f" for a in arrays):
        return np.concatenate(arrays)
    values: list[Any] = []
    for n, a in pieces:  # the values as the messages held them (a float NaN stands for a missing one)
        if a is None:
            values.extend([None] * n)
        elif a.dtype == object:
            values.extend(a.tolist())
        else:
            values.extend(None if a.ndim == 1 and a.dtype.kind == "f" and x != x else x for x in a.tolist())
    out = np.empty(len(values), dtype=object)
    out[:] = values
    return out


def _decode_one(data: bytes) -> Any:
    try:
        return _decoder.decode(data)
    except (msgspec.DecodeError, RecursionError):
        return None


def _as_float(v: Any) -> float:
    f = finite_float(v)
    return f if f is not None else (float(v) if isinstance(v, float) else np.nan)  # keeps ±inf


def _column(values: list[Any], bools: bool = True) -> NDArray[Any]:
    """int64 if every value is an int, float for numbers (NaN where missing) and equal-length number
    lists (2-D), object otherwise. numpy infers the type in C; only odd columns take the slow path.
    A true or false is not a number (numpy would read ``[false, 0]`` as ints): with ``bools`` the
    values are checked for them, and a column holding one is object."""
    arr = None
    if not (bools and any(_has_bool(v) for v in values)):
        with contextlib.suppress(ValueError, TypeError):  # ragged lists
            arr = np.asarray(values)
    if arr is not None:
        kind = arr.dtype.kind
        if kind == "i" and arr.ndim == 1:
            return arr.astype(np.int64)
        if kind in "iuf" and arr.ndim in (1, 2):
            return arr.astype(np.float64)
        if (
            kind == "O"
            and arr.ndim == 1
            and all(v is None or (isinstance(v, int | float) and not isinstance(v, bool)) for v in values)
        ):
            return np.asarray([np.nan if v is None else _as_float(v) for v in values], dtype=np.float64)
    # Text (a state's "peer": "ok" / "gone", an event's name) is a few distinct strings repeated: one
    # object each, shared, instead of one per message (≈ 50 B a message in a long log).
    out = np.empty(len(values), dtype=object)
    out[:] = [sys.intern(v) if type(v) is str else v for v in values]
    return out


def _has_bool(v: Any) -> bool:
    return v is True or v is False or (isinstance(v, list) and any(x is True or x is False for x in v))


def aligned_positions(rig: RigLog) -> tuple[F64, F64, F64] | None:
    """(t, q_m, q_s) on the master's state times; the slave's q is linearly interpolated where the
    two sites' ticks differ (a live rig) and taken as is where they coincide (the simulator).
    Only the span both sites cover is kept. None if either state topic is missing."""
    ms, ss = rig.get("master/state"), rig.get("slave/state")
    if ms is None or ss is None or not (ms.has("q") and ss.has("q") and ms.has("t") and ss.has("t")):
        return None
    t_m, q_m = ms.t, ms.vec("q")
    t_s, q_s = ss.t, ss.vec("q")
    if q_m.shape[1] != q_s.shape[1]:
        return None
    if t_m.shape == t_s.shape and np.array_equal(t_m, t_s):
        return t_m, q_m, q_s
    keep = (t_m >= t_s.min(initial=np.inf)) & (t_m <= t_s.max(initial=-np.inf))
    order = np.argsort(t_s, kind="stable")
    t_s, q_s = t_s[order], q_s[order]
    t = t_m[keep]
    q_s_on_m = np.stack([np.interp(t, t_s, q_s[:, j]) for j in range(q_s.shape[1])], axis=-1)
    return t, q_m[keep], q_s_on_m.reshape(t.shape[0], q_s.shape[1])
