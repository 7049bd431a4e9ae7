"""Logs that open well in Foxglove (docs/foxglove.md): every ``/foxglove/*`` message of a sim log and
of a live log validates against the official Foxglove JSON Schemas (the test suite's own copy, from
the npm package @foxglove/schemas, tests/foxglove_schemas/README.md), the logs' schema records are
those schemas, a sim log is stamped from a real start time, the live log's ``log_time`` is rig
time, the events reach the Log topic with their level, and the shipped layout opens topics the logs
have."""

from __future__ import annotations

import functools
import itertools
import json
import random
import time
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from mcap.reader import make_reader

from teleop.recorder.node import RIG_STAMP_SKEW_S, Recorder
from teleop.shared.log import foxglove as fx
from tests.cli_util import teleop, teleop_main
from tests.live_util import DELAYED_UP_DURATION_S, REPO, UpRun

SCHEMA_DIR = Path(__file__).with_name("foxglove_schemas")
LAYOUT = REPO / "docs" / "foxglove" / "teleop-layout.json"
OFFICIAL = {fx.SCENE_TOPIC: "SceneUpdate", fx.TF_TOPIC: "FrameTransforms", fx.LOG_TOPIC: "Log"}


@functools.cache
def _validators() -> dict[str, jsonschema.protocols.Validator]:
    out = {}
    for topic, name in OFFICIAL.items():
        schema = json.loads((SCHEMA_DIR / f"{name}.json").read_text())
        cls = jsonschema.validators.validator_for(schema)
        cls.check_schema(schema)
        out[topic] = cls(schema)
    return out


def _read(path: Path) -> tuple[dict[str, list[tuple[int, int, Any]]], dict[str, tuple[str, str, bytes]]]:
    """topic → [(log_time, publish_time, payload)] in file order; topic → (schema name, encoding, data)."""
    msgs: dict[str, list[tuple[int, int, Any]]] = {}
    schemas: dict[str, tuple[str, str, bytes]] = {}
    with open(path, "rb") as f:
        for schema, channel, m in make_reader(f).iter_messages(log_time_order=False):
            msgs.setdefault(channel.topic, []).append((m.log_time, m.publish_time, json.loads(m.data)))
            if schema is not None:
                schemas[channel.topic] = (schema.name, schema.encoding, schema.data)
    return msgs, schemas


def _check_foxglove(msgs: dict[str, list[tuple[int, int, Any]]], schemas: dict[str, tuple[str, str, bytes]]) -> None:
    """Every message of the official Foxglove topics validates; their schema records are the official
    schemas (name foxglove.X, encoding jsonschema)."""
    validators = _validators()
    for topic, name in OFFICIAL.items():
        assert msgs.get(topic), f"no {topic} in the log"
        sname, encoding, data = schemas[topic]
        assert (sname, encoding) == (f"foxglove.{name}", "jsonschema")
        assert json.loads(data) == json.loads((SCHEMA_DIR / f"{name}.json").read_text()), topic
        for _lt, _pt, m in msgs[topic]:
            errors = list(validators[topic].iter_errors(m))
            assert not errors, (topic, errors[0].message, list(errors[0].path))


def _layout_topics(rig: str) -> set[str]:
    """Every topic the shipped layout opens (3D topics, plot paths, the Log panel), for rig ``rig``."""
    cfg = json.loads(LAYOUT.read_text())["configById"]
    out: set[str] = set()
    for panel_id, c in cfg.items():
        kind = panel_id.split("!", 1)[0]
        if kind == "3D":
            out |= set(c["topics"])
        elif kind == "Plot":
            out |= {p["value"].split(".", 1)[0] for p in c["paths"]}
        elif kind == "RosOut":
            out.add(c["topicToRender"])
    assert {"3D", "Plot", "RosOut"} <= {k.split("!", 1)[0] for k in cfg}
    return {t.replace("teleop/demo/", f"teleop/{rig}/") for t in out}


# ---------------------------------------------------------------- pure


@pytest.mark.parametrize("model", ["mass", "planar2r"])
@pytest.mark.parametrize("env", ["free", "msd", "wall"])
def test_scene_and_transforms_validate_and_a_broken_one_does_not(model: str, env: str) -> None:
    v = _validators()
    geo = fx.SceneGeometry(model=model, env_kind=env, env_position=(0.4, 0.2) if model == "planar2r" else (0.4,))
    q = [0.3, -0.4] if model == "planar2r" else [0.25]
    ns = 1_797_000_000_123_456_789
    scene = fx.scene_update(geo, q, [x - 0.1 for x in q], 0.0, ns)
    tf = fx.frame_transforms(geo, q, q, None, ns)
    assert v[fx.SCENE_TOPIC].is_valid(scene) and v[fx.TF_TOPIC].is_valid(tf)
    assert scene["entities"][0]["timestamp"] == {"sec": 1_797_000_000, "nsec": 123_456_789}
    frames = {e["frame_id"] for e in scene["entities"]}
    assert frames <= {x["child_frame_id"] for x in tf["transforms"]} | {"world"}
    # The validator is not vacuous: a line without its type, a transform without rotation fail.
    scene["entities"][-1]["lines"][0].pop("type")
    tf["transforms"][0].pop("rotation")
    assert not v[fx.SCENE_TOPIC].is_valid(scene) and not v[fx.TF_TOPIC].is_valid(tf)


def test_log_levels_follow_the_event() -> None:
    v = _validators()[fx.LOG_TOPIC]
    for event, level in (
        ("diverged", 4),
        ("recorder lost messages", 4),
        ("log write failed", 4),
        ("peer gone", 3),
        ("late packets", 3),
        ("skipped ticks", 3),
        ("started", 2),
        ("stopped", 2),
        ("peer ok", 2),
        ("settings changed", 2),
    ):
        msg = fx.log_message({"t": 1.5, "source": "slave", "event": event, "detail": {"n": 1}}, 2_000_000_001)
        assert v.is_valid(msg) and msg["level"] == level, event
        assert msg["name"] == "slave" and msg["message"] == f'{event}: {{"n": 1}}'
    assert not v.is_valid(fx.log_message({"event": "x"}, 0) | {"level": 7})


def test_ghost_follows_the_packets_and_zero_fills_a_gap() -> None:
    """q̇* = r* − λq*, r* = √(2/b) u_s: a constant u_s drives q* to r*/λ; after a gap with
    ``zero`` it decays, with ``hold`` it keeps going."""
    for policy in ("zero", "hold"):
        geo = fx.SceneGeometry(b=2.0, lam=1.0, on_missing=policy)
        view = fx.SlaveView(geo)
        view.start([0.0])
        for k in range(20001):  # 20 s at 1 kHz, r* = 1
            view.feed(k / 1000, [1.0])
        assert view.q is not None and view.q[0] == pytest.approx(1.0, abs=1e-6)
        view.feed(30.0, [1.0])  # 10 s without packets
        assert view.q[0] == (pytest.approx(1.0, abs=1e-6) if policy == "hold" else pytest.approx(0.0, abs=1e-3))


def test_hostile_payloads_derive_nothing_invalid_and_never_raise(tmp_path: Path) -> None:
    """The recorder derives from whatever the open bus carries: wrong types, lengths, huge ints,
    absurd times are skipped; what it does derive validates; log_time falls back to the receipt."""
    rnd = random.Random(3)
    values = [None, True, 1, 0.5, 1e308, 2**2000, "x", [], [1.0], [0.1, 0.2], [2**2000], ["a"], {"a": 1}, [[1]]]
    v = _validators()
    for geo in (None, fx.SceneGeometry(), fx.SceneGeometry(model="planar2r", env_kind="msd", env_position=(0.1, 0.2))):
        d = fx.LiveDeriver(geo)
        shorts = ["master/state", "slave/state", "channel/to_slave", "channel/stats", "events", "epoch"]
        for i in range(3000):
            keys = ("t", "q", "wave", "L", "event", "source", "detail", "n_joints", "rate_hz")
            msg = {k: rnd.choice(values) for k in keys if rnd.random() < 0.7}
            if rnd.random() < 0.5:
                msg |= {"t": i / 100, "q": [rnd.uniform(-3, 3)] * rnd.choice([1, 2]), "n_joints": rnd.choice([1, 2])}
                msg |= {"rate_hz": 1000.0, "event": "x", "source": "y"}
            for topic, out in d.take(rnd.choice(shorts), msg, 10**18 + i):
                assert topic not in v or v[topic].is_valid(out), (topic, out)
    rec = Recorder(tmp_path / "r.mcap")
    try:
        epoch_ns = time.time_ns()
        rec.write("teleop/x/epoch", epoch_ns, b'{"epoch_ns": %d, "rate_hz": 1000.0, "n_joints": 1}' % epoch_ns, None)
        now = epoch_ns + 5 * 10**9
        for t, want in ((4.999, epoch_ns + 4_999_000_000), (2**2000, now), (1e300, now), (-100.0, now), ("1", now)):
            assert rec.log_time_ns({"t": t}, now) == want, t
    finally:
        rec.close()


# ---------------------------------------------------------------- logs


@pytest.mark.live
def test_sim_log_opens_in_foxglove(tmp_path: Path) -> None:
    """``teleop sim``: stamped from when it ran (a real date), every Foxglove message valid, the
    scene decimated, the layout's topics all there; ``--start-time`` sets rig t = 0."""
    log = tmp_path / "sim.mcap"
    before = time.time_ns()
    out = teleop_main("sim", "paper_loss2", "--duration", "2", "--rig", "demo", "--log", str(log), "--quiet")
    assert out.returncode == 0, out.stderr
    msgs, schemas = _read(log)
    _check_foxglove(msgs, schemas)
    states = msgs["teleop/demo/master/state"]
    first = min(lt for v in msgs.values() for lt, _pt, _m in v)
    assert before - 1e9 < first < time.time_ns(), first  # not 1970
    assert all(lt == pt == first + round(m["t"] * 1e9) for lt, pt, m in states)
    assert 70 <= len(msgs[fx.SCENE_TOPIC]) <= 90  # 40 Hz over 2 s, not one per tick
    levels = [(m["level"], m["message"].split(":")[0]) for _lt, _pt, m in msgs[fx.LOG_TOPIC]]
    assert levels == [(2, "started"), (2, "stopped")]
    assert _layout_topics("demo") <= set(msgs), _layout_topics("demo") - set(msgs)

    fixed = tmp_path / "fixed.mcap"
    out = teleop_main(
        "sim", "sim_offset", "--duration", "0.2", "--start-time", "2026-12-18T09:00:00Z", "--log", str(fixed)
    )
    assert out.returncode == 0, out.stderr
    first_state = _read(fixed)[0]["teleop/sim/master/state"][0]
    assert first_state[0] == 1_797_584_400 * 10**9 and first_state[2]["t"] == 0.0
    bad = teleop("sim", "sim_offset", "--duration", "0.2", "--start-time", "yesterday", "--log", str(tmp_path / "x"))
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0 and "--start-time" in bad.stderr
    assert not (tmp_path / "x").exists()


@pytest.mark.live
def test_live_log_opens_in_foxglove(delayed_up_run: UpRun) -> None:
    """A short real rig (``teleop up``, the session's shared run, tests/conftest.py's ``delayed_up_run``):
    ``log_time`` of every state is epoch + t (monotonic), ``publish_time`` the site's put, a little
    later; every Foxglove message valid; each event is a Log line at its rig time with its level; the
    layout's topics all there."""
    name, log = delayed_up_run.name, delayed_up_run.log
    duration = DELAYED_UP_DURATION_S
    assert delayed_up_run.rc in (0, 3), delayed_up_run.stderr
    msgs, schemas = _read(log)
    _check_foxglove(msgs, schemas)
    epoch_ns = msgs[f"teleop/{name}/epoch"][0][2]["epoch_ns"]
    for site in ("master", "slave"):
        states = msgs[f"teleop/{name}/{site}/state"]
        assert len(states) > 500, site  # a loaded machine skips ticks, a starved recorder loses some
        log_t = [lt for lt, _pt, _m in states]
        assert log_t == [epoch_ns + round(m["t"] * 1e9) for _lt, _pt, m in states], site
        assert all(a < b for a, b in itertools.pairwise(log_t)), site
        lag_s = sorted((pt - lt) / 1e9 for lt, pt, _m in states)
        # the site's put: after its tick started (how long after depends on the load)
        assert lag_s[0] > -0.01 and 0 < lag_s[len(lag_s) // 2] < RIG_STAMP_SKEW_S, (lag_s[0], lag_s[len(lag_s) // 2])
    n_scene = len(msgs[fx.SCENE_TOPIC])
    assert 0.7 * 40 * duration < n_scene < 40 * (duration + 1), n_scene
    # The geometry is the rig's scenario (from teleop/<rig>/scenario): the msd spring is drawn.
    last = {e["id"]: e for e in msgs[fx.SCENE_TOPIC][-1][2]["entities"]}
    assert len(last["environment"]["lines"]) == 2 and last["master"]["cubes"], last.keys()
    events = [m for _lt, _pt, m in msgs[f"teleop/{name}/events"]]
    lines = msgs[fx.LOG_TOPIC]
    assert len(lines) == len(events) and {e["event"] for e in events} >= {"started", "stopped"}
    for (lt, _pt, line), ev in zip(lines, events, strict=True):
        assert line["name"] == ev["source"] and line["message"].split(":")[0] == ev["event"]
        assert line["level"] == fx.log_level(ev["event"])
        if ev["t"] > 0:  # `waiting for master` says t = 0 before the rig has a time
            assert lt == epoch_ns + round(ev["t"] * 1e9)
    assert _layout_topics(name) <= set(msgs), _layout_topics(name) - set(msgs)
