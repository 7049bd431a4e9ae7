"""The data contract (docs/design.md §5): key expressions, JSON payloads and their JSON Schemas.

Every payload is one JSON object. Wave packets: ``seq``, ``t``, ``wave`` (+ ``L`` after the relay).
States: ``t``, ``q``, ``qd``, ``r``, ``tau``, ``f_ext``, ``late_us``, ``rx_age_us``, ``rx_seq`` (+ ``seq``,
``x`` task position, ``stored`` = ½ rᵀ M r). Channel stats: ``t``, ``L``, ``delivered``, ``dropped``,
``energy``, ``generated`` (+ ``lost``, the current loss settings). The schemas avoid ``$ref`` so Foxglove reads them.
"""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path
from typing import Any

import msgspec

__all__ = [
    "SCHEMAS",
    "SETTINGS_MAX_BYTES",
    "WavePacket",
    "decode_wave",
    "encode",
    "max_payload_bytes",
    "schema_for_topic",
    "topics",
]

_num = {"type": "number"}
_vec = {"type": "array", "items": {"type": "number"}}
_int = {"type": "integer"}


def _obj(title: str, props: dict[str, Any], required: list[str]) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": props, "required": required}


WAVE_SCHEMA = _obj(
    "teleop.WavePacket",
    {"seq": _int, "t": _num, "wave": _vec, "L": _num},
    ["seq", "t", "wave"],
)
STATE_SCHEMA = _obj(
    "teleop.SiteState",
    {
        "seq": _int,
        "t": _num,
        "q": _vec,
        "qd": _vec,
        "r": _vec,
        "tau": _vec,
        "f_ext": _vec,
        "x": _vec,
        "stored": _num,
        "late_us": _num,
        "rx_age_us": _num,
        "rx_seq": _int,
        "peer": {"type": "string"},
    },
    ["t", "q", "qd", "r", "tau", "f_ext", "late_us", "rx_age_us", "rx_seq"],
)
STATS_SCHEMA = _obj(
    "teleop.ChannelStats",
    {
        "t": _num,
        "L": _num,
        "L_to_master": _num,
        "delivered": _int,
        "dropped": _int,
        "lost": _int,
        "energy": _num,
        "generated": _num,
        "model": {"type": "string"},
        "apply": {"type": "string"},
        "rate": _num,
        "period_s": _num,
        "delay_s": _num,
        "in_flight": _int,
    },
    ["t", "L", "delivered", "dropped", "energy", "generated"],
)
GENERIC_SCHEMA = {"title": "teleop.Json", "type": "object"}

SCHEMAS: dict[str, dict[str, Any]] = {
    "master/wave": WAVE_SCHEMA,
    "slave/wave": WAVE_SCHEMA,
    "channel/to_slave": WAVE_SCHEMA,
    "channel/to_master": WAVE_SCHEMA,
    "master/state": STATE_SCHEMA,
    "slave/state": STATE_SCHEMA,
    "channel/stats": STATS_SCHEMA,
}


_str = {"type": "string"}
_bool = {"type": "boolean"}
_LOSS_PROPS: dict[str, Any] = {
    "model": _str,
    "apply": _str,
    "period_s": _num,
    "rate": _num,
    "terms": _int,
    "phase_s": _num,
    "p": _num,
    "p_gb": _num,
    "p_bg": _num,
    "loss_good": _num,
    "loss_bad": _num,
}
# The runtime topics of the live rig (docs/contract.md, Runtime topics).
RUNTIME_SCHEMAS: dict[str, dict[str, Any]] = {
    "epoch": _obj(
        "teleop.Epoch", {"epoch_ns": _int, "rate_hz": _num, "n_joints": _int}, ["epoch_ns", "rate_hz", "n_joints"]
    ),
    "channel/set": _obj(
        "teleop.ChannelSet",
        _LOSS_PROPS | {"delay_s": _num, "jitter_s": _num, "id": {"type": ["string", "number", "null"]}},
        [],
    ),
    "channel/settings": _obj(
        "teleop.ChannelSettings",
        {
            "t": _num,
            "ok": _bool,
            "error": _str,
            "id": {"type": ["string", "number", "null"]},
            "loss": _obj("teleop.LossSettings", _LOSS_PROPS, []),
            "delay_s": _num,
            "jitter_s": _num,
        },
        ["t", "ok", "error", "loss", "delay_s", "jitter_s"],
    ),
    "operator": _obj(
        "teleop.OperatorCommand",
        {"kind": _str, "amplitude": _vec, "width_s": _num, "target": _vec, "active": _bool},
        ["kind"],
    ),
    "events": _obj(
        "teleop.Event",
        {"t": _num, "source": _str, "event": _str, "detail": {"description": "any JSON value, or null"}},
        ["t", "source", "event"],
    ),
    "scenario": _obj(
        "teleop.Scenario",
        {
            "toml": {
                "type": "string",
                "description": "the resolved scenario (teleop.shared.core.config.scenario_toml)",
            },
            "provenance": {"type": "object", "additionalProperties": _str},
        },
        ["toml", "provenance"],
    ),
    "recorder/status": _obj(
        "teleop.RecorderStatus",
        {"t": _num, "path": _str, "writing": _bool, "messages": _int, "bad": _int, "lost": _int, "error": _str},
        ["t", "path", "writing"],
    ),
}
# Topics derived for Foxglove (shared/log/foxglove.py, docs/foxglove.md): the official schemas of the npm
# package @foxglove/schemas (shared/core/foxglove_schemas/README.md), and the tracking error.
FOXGLOVE_TOPICS = {
    "/foxglove/scene": "SceneUpdate",
    "/foxglove/tf": "FrameTransforms",
    "/foxglove/log": "Log",
}
TRACKING_SCHEMA = _obj("teleop.Tracking", {"t": _num, "e": _vec}, ["t", "e"])
_FOXGLOVE_DIR = Path(__file__).with_name("foxglove_schemas")


@functools.cache
def foxglove_schema(name: str) -> dict[str, Any]:
    """The official JSON Schema of ``foxglove.<name>`` (SceneUpdate, FrameTransforms, Log)."""
    schema: dict[str, Any] = json.loads((_FOXGLOVE_DIR / f"{name}.json").read_text())
    return schema


def topics(rig: str) -> dict[str, str]:
    """Short name → key expression for one rig (``teleop/<rig>/...``)."""
    names = [*SCHEMAS, "channel/set", "channel/settings", "operator", "epoch", "events"]
    return {n: f"teleop/{rig}/{n}" for n in names}


def schema_for_topic(topic: str) -> dict[str, Any]:
    """The JSON Schema of a key expression ``teleop/<rig>/<name>``, or of a Foxglove topic
    (``/foxglove/...``); a generic object if unknown."""
    if topic in FOXGLOVE_TOPICS:
        return foxglove_schema(FOXGLOVE_TOPICS[topic])
    if topic == "/foxglove/tracking":
        return TRACKING_SCHEMA
    parts = topic.split("/", 2)
    name = parts[2] if len(parts) == 3 else topic
    return SCHEMAS.get(name) or RUNTIME_SCHEMAS.get(name, GENERIC_SCHEMA)


_encoder = msgspec.json.Encoder()


def encode(obj: dict[str, Any]) -> bytes:
    return _encoder.encode(obj)


class WavePacket(msgspec.Struct):
    seq: int
    t: float
    wave: list[float]
    L: float = 1.0


_wave_decoder = msgspec.json.Decoder(WavePacket)
MAX_SEQ = 1 << 53  # a tick index: 285 000 years at 1 kHz, and exact as a float (seq·dt must not overflow)
SETTINGS_MAX_BYTES = 4096  # a channel/set request: the [channel.loss] keys, delay_s, jitter_s, an id


def max_payload_bytes(n: int) -> int:
    """The longest payload a control-path subscriber (wave packets, operator commands) decodes for
    ``n`` numbers: 512 bytes of keys and small values plus 64 a number (a float is at most 24
    characters in JSON). A longer payload is dropped by its length, before any decoding."""
    return 512 + 64 * n


def decode_wave(data: bytes, n: int) -> WavePacket | None:
    """A validated wave packet with ``n`` finite components, or None for anything malformed
    (longer than :func:`max_payload_bytes`, not JSON, truncated, wrong types, wrong length,
    non-finite values, seq negative or ≥ 2⁵³)."""
    if len(data) > max_payload_bytes(n):
        return None
    try:
        pkt = _wave_decoder.decode(data)
    except (msgspec.DecodeError, RecursionError):
        return None
    if len(pkt.wave) != n or not 0 <= pkt.seq < MAX_SEQ or not math.isfinite(pkt.t) or not math.isfinite(pkt.L):
        return None
    if not all(math.isfinite(x) for x in pkt.wave):
        return None
    return pkt


def field_kinds(name: str) -> dict[str, str]:
    """The fields of a contract message (short name, ``master/state``) and their kinds — ``number``,
    ``integer``, ``vector`` (a list of numbers) or ``string`` — from its JSON Schema; {} for a name
    that is not in the contract."""
    props = SCHEMAS.get(name, {}).get("properties", {})
    kinds = {"number": "number", "integer": "integer", "array": "vector", "string": "string"}
    return {f: kinds[p["type"]] for f, p in props.items() if p.get("type") in kinds}


def schema_bytes(topic: str) -> bytes:
    return json.dumps(schema_for_topic(topic)).encode()
