"""The one message contract (teleop.shared.core.messages, docs/contract.md) against real messages.

Every message a process published in a real ``teleop up`` run (the session's ``delayed_up_run``) and
every message of a ``teleop sim --log`` log decodes strictly into its topic's Struct, and encodes back
to the same JSON object (a field renamed, dropped or added in the Struct fails that); every MCAP
channel carries the schema generated from its Struct. The dashboard's commands (``operator``,
``channel/set``), which that run has no dashboard to make, come from the dashboard's real controls.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import msgspec
import pytest
from mcap.reader import make_reader

from teleop.shared.core import messages as m
from tests.cli_util import teleop
from tests.live_util import UpRun

# What each process of a live rig publishes (docs/contract.md); a live log has all of them.
LIVE_TOPICS = {
    "master/wave": "master",
    "slave/wave": "slave",
    "channel/to_slave": "channel",
    "channel/to_master": "channel",
    "master/state": "master",
    "slave/state": "slave",
    "channel/stats": "channel",
    "channel/settings": "channel",
    "epoch": "master",
    "events": "every process",
    "scenario": "master",
    "recorder/status": "recorder",
}


def _read(path: Path) -> tuple[dict[str, list[bytes]], dict[str, tuple[str, dict[str, Any]]]]:
    """(short topic → its payloads, topic → (schema name, schema)) of an MCAP log."""
    payloads: dict[str, list[bytes]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        schemas = {
            ch.topic: (summary.schemas[ch.schema_id].name, json.loads(summary.schemas[ch.schema_id].data))
            for ch in summary.channels.values()
        }
        for _s, ch, msg in reader.iter_messages(log_time_order=False):
            if ch.topic.startswith("teleop/"):
                payloads.setdefault(ch.topic.split("/", 2)[2], []).append(bytes(msg.data))
            elif ch.topic == m.TRACKING_TOPIC:
                payloads.setdefault(ch.topic, []).append(bytes(msg.data))
    return payloads, schemas


def assert_conforms(struct: Any, data: Iterable[bytes]) -> int:
    """Every payload decodes strictly into ``struct`` and encodes back to the same JSON object;
    returns how many there were."""
    n = 0
    for payload in data:
        obj = msgspec.json.decode(payload, type=struct, strict=True)
        assert msgspec.to_builtins(obj) == msgspec.json.decode(payload), (struct.__name__, payload[:300])
        n += 1
    return n


@pytest.fixture(scope="module")
def live(delayed_up_run: UpRun) -> tuple[dict[str, list[bytes]], dict[str, tuple[str, dict[str, Any]]]]:
    assert delayed_up_run.rc in (0, 3), delayed_up_run.stderr[-3000:]  # 3: the recorder lost messages
    return _read(delayed_up_run.log)


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, list[bytes]], dict[str, Any]]:
    path = tmp_path_factory.mktemp("contract") / "sim.mcap"
    out = teleop("sim", "paper_loss2", "--duration", "2", "--log", str(path))
    assert out.returncode == 0, out.stderr
    return _read(path)


@pytest.mark.live
@pytest.mark.parametrize("name", LIVE_TOPICS, ids=lambda n: n.replace("/", "_"))
def test_live_messages_decode_strictly_into_their_struct(live: Any, name: str) -> None:
    """What the rig's processes published, as the recorder wrote it, is exactly its Struct."""
    payloads, _schemas = live
    assert payloads.get(name), f"no {name} messages from the {LIVE_TOPICS[name]} in the live log"
    assert assert_conforms(m.MESSAGES[name], payloads[name]) == len(payloads[name])


@pytest.mark.live
def test_live_optional_fields_are_there(live: Any) -> None:
    """The fields only the live rig writes (the sim's messages leave them out) are in its messages."""
    payloads, _schemas = live
    states = [msgspec.json.decode(p, type=m.SiteState) for p in payloads["master/state"]]
    assert all(s.peer in ("ok", "gone") for s in states)
    stats = [msgspec.json.decode(p, type=m.ChannelStats) for p in payloads["channel/stats"]]
    assert all(isinstance(s.in_flight, int) for s in stats)


@pytest.mark.live
def test_live_channels_carry_the_generated_schemas(live: Any) -> None:
    """Every MCAP channel's schema is the one generated from its Struct (or Foxglove's official one),
    named by its title; none is the generic object."""
    _payloads, schemas = live
    for topic, (name, schema) in schemas.items():
        assert schema == m.schema_for_topic(topic), topic
        assert name == schema["title"] != "teleop.Json", topic
        struct = m.message_for_topic(topic)
        if struct is not None:
            assert schema == m.schema(struct) and schema.get("properties"), topic
    assert {t.split("/", 2)[2] for t in schemas if t.startswith("teleop/")} >= set(LIVE_TOPICS)


@pytest.mark.live
def test_sim_log_messages_decode_strictly(sim_log: Any) -> None:
    """The simulator's log: every message of each contract topic, and the tracking error."""
    payloads, schemas = sim_log
    for name, struct in [*m.CONTROL_MESSAGES.items(), (m.TRACKING_TOPIC, m.Tracking)]:
        assert assert_conforms(struct, payloads[name]) > 0, name
    states = [msgspec.json.decode(p, type=m.SiteState) for p in payloads["slave/state"]]
    assert all(s.peer is msgspec.UNSET for s in states)  # the simulator has no watchdog
    for topic, (name, schema) in schemas.items():
        assert schema == m.schema_for_topic(topic) and name == schema["title"], topic


@pytest.mark.live
def test_a_renamed_field_fails(sim_log: Any) -> None:
    """The check above is not vacuous: the same messages against a Struct with one field renamed
    (``rx_seq``, a required one; ``L``, the relay's factor) do not pass, nor with it renamed and
    given a default (it decodes, but does not give the message back)."""
    payloads, _schemas = sim_log

    def renamed(struct: Any, old: str, new: str, default: Any = msgspec.NODEFAULT) -> Any:
        fields = []
        for f in msgspec.structs.fields(struct):
            name, d = (new, default) if f.name == old else (f.name, f.default)
            fields.append((name, f.type) if d is msgspec.NODEFAULT else (name, f.type, d))
        return msgspec.defstruct(struct.__name__, fields, kw_only=True)

    assert assert_conforms(renamed(m.SiteState, "rx_seq", "rx_seq"), payloads["master/state"]) > 0
    with pytest.raises(msgspec.ValidationError, match="missing required field `rx_seq2`"):
        assert_conforms(renamed(m.SiteState, "rx_seq", "rx_seq2"), payloads["master/state"])
    with pytest.raises(msgspec.ValidationError, match="missing required field `factor`"):
        assert_conforms(renamed(m.RelayedWave, "L", "factor"), payloads["channel/to_slave"])
    with pytest.raises(AssertionError):
        assert_conforms(renamed(m.RelayedWave, "L", "factor", 1.0), payloads["channel/to_slave"])


def test_dashboard_commands_decode_strictly() -> None:
    """The operator commands and channel/set requests the dashboard's controls publish."""
    import types

    import viser

    from teleop.dashboard.controls import Controls
    from teleop.shared.runtime.ports import free_port

    sent: list[tuple[str, dict[str, Any]]] = []
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        ctl = Controls(server, lambda name, payload: sent.append((name, payload)), n_task=2)
        ctl.force_pulse()
        ctl.hand("start", [0.1, 0.2])
        ctl.release_hand()
        person = types.SimpleNamespace(client=object())  # a change a person made on the page
        for change in ({"model": "fejer"}, {"rate": 0.05}, {"delay_s": 0.02}):  # as the widgets' callbacks
            ctl._set(person, change)
    finally:
        server.stop()
    names = {name for name, _p in sent}
    assert names == {"operator", "channel/set"}, sent
    for name, payload in sent:
        assert assert_conforms(m.MESSAGES[name], [m.encode(payload)]) == 1


def test_relay_settings_conform_whatever_the_request_id() -> None:
    """The relay echoes a request's ``id`` in its settings: an id that is not a string, a number or
    null is rejected (with the reason) rather than published outside the contract."""
    from teleop.channel.node import Settings
    from teleop.scenarios import path as scenario_path
    from teleop.shared.core.config import apply_overrides, load_raw

    p = scenario_path("paper_loss2")
    st = Settings(apply_overrides(load_raw(p), []), str(p.parent))
    for rid, accepted in (
        ("a1", True),
        (3, True),
        (2.5, True),
        (None, True),
        ([1], False),
        ({"x": 1}, False),
        (True, False),
    ):
        ok, err, got = st.change({"rate": 0.05, "id": rid})
        assert ok is accepted and (ok or err == "id: must be a string, a number or null"), (rid, err)
        assert assert_conforms(m.ChannelSettings, [m.encode(st.message(1.0, ok, err, got))]) == 1
