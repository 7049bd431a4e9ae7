"""The data contract (docs/contract.md): every message, once, as a msgspec Struct; the key
expressions; the JSON Schema of each MCAP channel, generated from its Struct; the wave-packet
validator every subscriber on the control path uses.

A Struct's fields are the payload's keys in their order on the wire (msgspec encodes them in
declaration order); a field whose default is ``UNSET`` is optional and left out when unset (a state
from the simulator has no ``peer``, its channel stats no ``in_flight``). The schemas avoid ``$ref``
(nested Structs are inlined) so Foxglove reads them; each is titled ``teleop.<Struct name>``.
"""

from __future__ import annotations

import copy
import functools
import json
import math
from pathlib import Path
from typing import Any, TypeVar

import msgspec
from msgspec import UNSET, UnsetType

__all__ = [
    "CONTROL_MESSAGES",
    "MESSAGES",
    "ROLES",
    "SCHEMAS",
    "SETTINGS_MAX_BYTES",
    "BadPacket",
    "ChannelSet",
    "ChannelSettings",
    "ChannelStats",
    "Epoch",
    "Event",
    "LossSettings",
    "OperatorCommand",
    "RecorderStatus",
    "RelayedWave",
    "Scenario",
    "SiteState",
    "Tracking",
    "WavePacket",
    "check_wave",
    "decode_wave",
    "encode",
    "lenient",
    "max_payload_bytes",
    "message_for_topic",
    "schema",
    "schema_for_topic",
    "topics",
]

# The processes of a rig, each with its liveliness token ``teleop/<rig>/alive/<role>`` and its rights on
# a secured bus (teleop.shared.runtime.security).
ROLES: tuple[str, ...] = ("master", "slave", "channel", "recorder", "dashboard")

Id = str | int | float | None  # a channel/set request's ``id``, echoed in the settings that answer it


# ---------------------------------------------------------------- the control path (docs/design.md §5)


class WavePacket(msgspec.Struct, gc=False):
    """A site's wave packet (master/wave: u_m, slave/wave: v_s): its tick ``seq``, rig time ``t`` (s)."""

    seq: int
    t: float
    wave: list[float]


class RelayedWave(msgspec.Struct, gc=False):
    """A wave packet after the relay (channel/to_slave: u_s, channel/to_master: v_m): ``seq`` and ``t``
    forwarded unchanged, ``wave`` = L·w, ``L`` the factor applied."""

    seq: int
    t: float
    wave: list[float]
    L: float


class SiteState(msgspec.Struct, gc=False):
    """A site's state at tick ``seq`` (``peer``: ``ok`` / ``gone``, live only)."""

    seq: int
    t: float
    q: list[float]
    qd: list[float]
    r: list[float]
    tau: list[float]
    f_ext: list[float]
    x: list[float]
    stored: float
    late_us: float
    rx_age_us: float
    rx_seq: int
    peer: str | UnsetType = UNSET


class ChannelStats(msgspec.Struct, gc=False):
    """The relay's counters, ledger and loss settings (``in_flight``: live only)."""

    t: float
    L: float
    L_to_master: float
    delivered: int
    dropped: int
    lost: int
    energy: float
    generated: float
    model: str
    apply: str
    rate: float
    period_s: float
    delay_s: float
    in_flight: int | UnsetType = UNSET


# ---------------------------------------------------------------- runtime topics of the live rig


class Epoch(msgspec.Struct):
    """Wall-clock ns of rig t = 0, the rig's rate and its joint count."""

    epoch_ns: int
    rate_hz: float
    n_joints: int


class LossSettings(msgspec.Struct):
    """The ``[channel.loss]`` keys (teleop.shared.core.config.LossCfg, in its order)."""

    model: str
    apply: str
    period_s: float
    rate: float
    terms: int
    phase_s: float
    p: float
    p_gb: float
    p_bg: float
    loss_good: float
    loss_bad: float


class ChannelSet(msgspec.Struct, kw_only=True):
    """A request to the relay: any subset of the ``[channel.loss]`` keys, ``delay_s``, ``jitter_s``,
    an ``id`` (validated by the relay like the scenario file)."""

    model: str | UnsetType = UNSET
    apply: str | UnsetType = UNSET
    period_s: float | UnsetType = UNSET
    rate: float | UnsetType = UNSET
    terms: int | UnsetType = UNSET
    phase_s: float | UnsetType = UNSET
    p: float | UnsetType = UNSET
    p_gb: float | UnsetType = UNSET
    p_bg: float | UnsetType = UNSET
    loss_good: float | UnsetType = UNSET
    loss_bad: float | UnsetType = UNSET
    delay_s: float | UnsetType = UNSET
    jitter_s: float | UnsetType = UNSET
    id: Id | UnsetType = UNSET


class ChannelSettings(msgspec.Struct):
    """The relay's settings, on every change (answering a request: its ``id``, ``ok``, ``error``) and at 1 Hz."""

    t: float
    ok: bool
    error: str
    id: Id
    loss: LossSettings
    delay_s: float
    jitter_s: float


class OperatorCommand(msgspec.Struct, kw_only=True):
    """A dashboard's command to the master: ``pulse`` (amplitude, width_s), ``handle`` (target, active), ``reset``."""

    kind: str
    amplitude: list[float] | UnsetType = UNSET
    width_s: float | UnsetType = UNSET
    target: list[float] | UnsetType = UNSET
    active: bool | UnsetType = UNSET


class Event(msgspec.Struct):
    """Something a process says happened at rig time ``t``; ``detail``: any JSON value, or null."""

    t: float
    source: str
    event: str
    detail: Any = None


class Scenario(msgspec.Struct):
    """The master's resolved scenario as TOML (teleop.shared.core.config.scenario_toml) and its provenance fields."""

    toml: str
    provenance: dict[str, str]


class RecorderStatus(msgspec.Struct, kw_only=True):
    """The recorder's 1 Hz status: the file, whether it is written, its counts; ``error`` when it fails."""

    t: float
    path: str
    writing: bool
    messages: int
    bad: int | UnsetType = UNSET
    lost: int | UnsetType = UNSET
    error: str | UnsetType = UNSET


class Tracking(msgspec.Struct):
    """The tracking error e = q_m − q_s at rig time ``t`` (/foxglove/tracking, docs/foxglove.md)."""

    t: float
    e: list[float]


# Short topic name (``teleop/<rig>/<name>``) → its message.
CONTROL_MESSAGES: dict[str, type[msgspec.Struct]] = {
    "master/wave": WavePacket,
    "slave/wave": WavePacket,
    "channel/to_slave": RelayedWave,
    "channel/to_master": RelayedWave,
    "master/state": SiteState,
    "slave/state": SiteState,
    "channel/stats": ChannelStats,
}
MESSAGES: dict[str, type[msgspec.Struct]] = CONTROL_MESSAGES | {
    "epoch": Epoch,
    "channel/set": ChannelSet,
    "channel/settings": ChannelSettings,
    "operator": OperatorCommand,
    "events": Event,
    "scenario": Scenario,
    "recorder/status": RecorderStatus,
}
TRACKING_TOPIC = "/foxglove/tracking"


# ---------------------------------------------------------------- JSON Schemas, generated


def _inline(node: Any, defs: dict[str, Any]) -> Any:
    """``node`` with every ``{"$ref": "#/$defs/X"}`` replaced by (a copy of) definition X."""
    if isinstance(node, dict):
        ref = node.get("$ref")
        if isinstance(ref, str) and ref.startswith("#/$defs/"):
            return _inline(defs[ref.removeprefix("#/$defs/")], defs)
        return {k: _inline(v, defs) for k, v in node.items()}
    if isinstance(node, list):
        return [_inline(v, defs) for v in node]
    return node


@functools.cache
def _schema(struct: type[msgspec.Struct]) -> dict[str, Any]:
    top = msgspec.json.schema(struct)
    defs = {name: d | {"title": f"teleop.{name}"} for name, d in top.get("$defs", {}).items()}
    out: dict[str, Any] = _inline(top, defs)
    out.pop("$defs", None)
    return out


def schema(struct: type[msgspec.Struct]) -> dict[str, Any]:
    """The JSON Schema of a message (``msgspec.json.schema``, nested Structs inlined, titled
    ``teleop.<name>``)."""
    return copy.deepcopy(_schema(struct))


GENERIC_SCHEMA: dict[str, Any] = {"title": "teleop.Json", "type": "object"}
SCHEMAS: dict[str, dict[str, Any]] = {name: _schema(s) for name, s in CONTROL_MESSAGES.items()}

# Topics derived for Foxglove (shared/log/foxglove.py, docs/foxglove.md): the official schemas of the npm
# package @foxglove/schemas (shared/core/foxglove_schemas/README.md), and the tracking error.
FOXGLOVE_TOPICS = {
    "/foxglove/scene": "SceneUpdate",
    "/foxglove/tf": "FrameTransforms",
    "/foxglove/log": "Log",
}
_FOXGLOVE_DIR = Path(__file__).with_name("foxglove_schemas")


@functools.cache
def foxglove_schema(name: str) -> dict[str, Any]:
    """The official JSON Schema of ``foxglove.<name>`` (SceneUpdate, FrameTransforms, Log)."""
    out: dict[str, Any] = json.loads((_FOXGLOVE_DIR / f"{name}.json").read_text())
    return out


def topics(rig: str) -> dict[str, str]:
    """Short name → key expression for one rig (``teleop/<rig>/...``)."""
    names = [*CONTROL_MESSAGES, "channel/set", "channel/settings", "operator", "epoch", "events"]
    return {n: f"teleop/{rig}/{n}" for n in names}


def message_for_topic(topic: str) -> type[msgspec.Struct] | None:
    """The message of a key expression ``teleop/<rig>/<name>`` (or ``/foxglove/tracking``), None if the
    topic is not the contract's."""
    if topic == TRACKING_TOPIC:
        return Tracking
    parts = topic.split("/", 2)
    return MESSAGES.get(parts[2]) if len(parts) == 3 and parts[0] == "teleop" else None


def schema_for_topic(topic: str) -> dict[str, Any]:
    """The JSON Schema of a key expression ``teleop/<rig>/<name>``, or of a Foxglove topic
    (``/foxglove/...``); a generic object if unknown."""
    if topic in FOXGLOVE_TOPICS:
        return foxglove_schema(FOXGLOVE_TOPICS[topic])
    struct = message_for_topic(topic)
    return _schema(struct) if struct is not None else GENERIC_SCHEMA


def schema_bytes(topic: str) -> bytes:
    """:func:`schema_for_topic` as the bytes of an MCAP schema record."""
    return json.dumps(schema_for_topic(topic)).encode()


def field_kinds(name: str) -> dict[str, str]:
    """The fields of a control-path message (short name, ``master/state``) and their kinds —
    ``number``, ``integer``, ``vector`` (a list of numbers) or ``string`` — from its schema; {} for a
    name that is not one."""
    props = SCHEMAS.get(name, {}).get("properties", {})
    kinds = {"number": "number", "integer": "integer", "array": "vector", "string": "string"}
    return {f: kinds[p["type"]] for f, p in props.items() if p.get("type") in kinds}


def lenient(struct: type[msgspec.Struct], name: str, defaults: dict[str, Any], **options: Any) -> Any:
    """A Struct type with ``struct``'s fields — names, types, order — where the fields named in
    ``defaults`` take those defaults (the others keep ``struct``'s): what a reader that takes
    messages missing some fields (any JSON can be put on an open bus) decodes into.
    ``options``: further Struct options (``forbid_unknown_fields``, ``gc``)."""
    fields = msgspec.structs.fields(struct)
    unknown = set(defaults) - {f.name for f in fields}
    if unknown:
        raise ValueError(f"{struct.__name__} has no field {sorted(unknown)[0]!r}")
    spec: list[Any] = []
    for f in fields:
        if f.name in defaults:
            spec.append((f.name, f.type, defaults[f.name]))
        elif f.default is not msgspec.NODEFAULT:
            spec.append((f.name, f.type, f.default))
        else:
            spec.append((f.name, f.type))
    return msgspec.defstruct(name, spec, kw_only=True, **options)


# ---------------------------------------------------------------- encoding and the packet validator

_encoder = msgspec.json.Encoder()


def encode(obj: Any) -> bytes:
    """One payload: a message (a Struct of this module) or any JSON value, as compact JSON."""
    return _encoder.encode(obj)


MAX_SEQ = 1 << 53  # a tick index: 285 000 years at 1 kHz, and exact as a float (seq·dt must not overflow)
SETTINGS_MAX_BYTES = 4096  # a channel/set request: the [channel.loss] keys, delay_s, jitter_s, an id


def max_payload_bytes(n: int) -> int:
    """The longest payload a control-path subscriber (wave packets, operator commands) decodes for
    ``n`` numbers: 512 bytes of keys and small values plus 64 a number (a float is at most 24
    characters in JSON). A longer payload is dropped by its length, before any decoding."""
    return 512 + 64 * n


W = TypeVar("W", WavePacket, RelayedWave)
_WAVE_DECODERS: dict[type[Any], msgspec.json.Decoder[Any]] = {
    WavePacket: msgspec.json.Decoder(WavePacket),
    RelayedWave: msgspec.json.Decoder(RelayedWave),
}


class BadPacket(ValueError):
    """A wave packet that is dropped; the message says why (for the ``bad packets`` events)."""


def _decoded(data: Any, n: int, kind: type[W]) -> W:
    """Length check (before any copy), strict decode, ``n`` finite components, finite ``t`` (and
    ``L``), 0 ≤ seq < 2⁵³; :class:`BadPacket` otherwise."""
    size = len(data)
    limit = max_payload_bytes(n)
    if size > limit:
        raise BadPacket(f"payload of {size} bytes is longer than {limit}")
    try:
        pkt: W = _WAVE_DECODERS[kind].decode(data if type(data) is bytes else data.to_bytes())
    except (msgspec.DecodeError, RecursionError):
        raise BadPacket("malformed payload") from None
    if len(pkt.wave) != n or not 0 <= pkt.seq < MAX_SEQ or not math.isfinite(pkt.t):
        raise BadPacket("malformed payload")
    if not all(math.isfinite(x) for x in pkt.wave) or (type(pkt) is RelayedWave and not math.isfinite(pkt.L)):
        raise BadPacket("malformed payload")
    return pkt


def check_wave(data: Any, n: int, dt_s: float, tick: int, max_ahead_ticks: int, kind: type[W] = WavePacket) -> W:  # type: ignore[assignment]
    """The one validator of a received wave packet (the relay's inputs; a site's, with ``kind``
    :class:`RelayedWave` or :class:`WavePacket`, which ignores ``L``). ``data``: bytes or a Zenoh
    ``ZBytes``, measured by its length before it is copied out. A packet is dropped
    (:class:`BadPacket`, saying why) if it is longer than :func:`max_payload_bytes` (``n``), not
    JSON, truncated, of wrong types (strict decode into ``kind``), with other than ``n`` components,
    a non-finite number, seq negative or ≥ 2⁵³, ``t`` off seq·dt by more than dt/2, or seq more
    than ``max_ahead_ticks`` ahead of the receiver's ``tick``."""
    pkt = _decoded(data, n, kind)
    if abs(pkt.t - pkt.seq * dt_s) > 0.5 * dt_s:
        raise BadPacket(f"t={pkt.t!r} does not match seq={pkt.seq}")
    if pkt.seq > tick + max_ahead_ticks:
        raise BadPacket(f"seq={pkt.seq} is far ahead of the rig clock (tick {tick})")
    return pkt


def decode_wave(data: Any, n: int, kind: type[W] = WavePacket) -> W | None:  # type: ignore[assignment]
    """A wave packet with ``n`` finite components (:func:`check_wave` without the clock checks), or
    None for anything malformed."""
    try:
        return _decoded(data, n, kind)
    except BadPacket:
        return None
