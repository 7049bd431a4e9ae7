"""MCAP logs of the data contract: a thin writer (one JSON Schema and channel per topic) and readers.

``log_time`` is when the recorder or simulator wrote the message; ``publish_time`` the sender's time.
Times are nanoseconds: wall-clock epoch ns in the live recorder, rig-time ns in the simulator.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from shared.messages import schema_bytes

__all__ = ["LogWriter", "iter_json", "read_topics"]

PROFILE = "teleop"


class LogWriter:
    """Writes JSON messages to MCAP, registering each topic's schema on first use."""

    def __init__(self, path: str | Path, chunk_size: int = 1 << 20, metadata: dict[str, str] | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._w = Writer(self._f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile=PROFILE, library="teleop")
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self.count = 0
        if metadata:
            self._w.add_metadata("teleop", metadata)
        self._closed = False

    def channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._w.register_schema(
                name=json.loads(schema_bytes(topic)).get("title", "teleop.Json"), encoding="jsonschema",
                data=schema_bytes(topic),
            )
            cid = self._w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            self._channels[topic] = cid
            self._seq[topic] = 0
        return cid

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        cid = self.channel(topic)
        seq = self._seq[topic]
        self._seq[topic] = seq + 1
        self._w.add_message(channel_id=cid, log_time=log_time_ns, data=data, publish_time=publish_time_ns,
                            sequence=seq)
        self.count += 1

    def flush(self) -> None:
        """Close the open chunk and push it to disk: what a crash can lose is bounded by flush cadence."""
        self._w.flush()
        self._f.flush()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._w.finish()
        self._f.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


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
