"""Provenance of live logs and the encodings on the bus, with real processes on loopback: the log of
``teleop up`` carries the scenario the rig ran (after its ``--set``), and ``teleop sim --from-log``
runs that scenario; a recorder started after the master asks for it; every payload a running rig
puts, and every reply it gives, declares ``application/json``."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from importlib import metadata
from pathlib import Path

import pytest
import zenoh

from teleop.scenarios import path as scenario_path
from teleop.shared.core.config import load_scenario, loads_scenario
from teleop.shared.log.mcaplog import read_provenance
from tests.cli_util import teleop
from tests.live_util import DELAYED_UP_SETS, UpRun, endpoint, rig, rig_name, wait_for_text

pytestmark = pytest.mark.live

SETS = DELAYED_UP_SETS


def test_up_log_carries_the_scenario_the_rig_ran(delayed_up_run: UpRun, tmp_path: Path) -> None:
    """The session's shared ``teleop up`` run (tests/conftest.py's ``delayed_up_run``, two ``--set``)."""
    name, log = delayed_up_run.name, delayed_up_run.log
    assert delayed_up_run.rc == 0, delayed_up_run.stderr
    fields, atts = read_provenance(log)
    assert fields["source"] == "teleop master" and fields["rig"] == name
    assert json.loads(fields["overrides"]) == SETS
    assert fields["zenoh"] == metadata.version("eclipse-zenoh") and fields["teleop_version"] == metadata.version(
        "teleop"
    )
    for key in ("mcap", "numpy", "host", "started", "recorder_host"):
        assert fields[key], key
    ran = loads_scenario(atts["scenario.toml"].data.decode())
    expected = load_scenario(scenario_path("paper_loss2"), SETS)
    # Every channel of the live log is described by its own schema (none by the generic object).
    from mcap.reader import make_reader

    with open(log, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    titles = {ch.topic: json.loads(summary.schemas[ch.schema_id].data).get("title") for ch in summary.channels.values()}
    assert f"teleop/{name}/scenario" in titles and "teleop.Json" not in titles.values(), titles
    assert replace(ran, base_dir=expected.base_dir) == expected
    assert ran.channel.delay_s == 0.002 != load_scenario(scenario_path("paper_loss2")).channel.delay_s

    out = teleop("inspect", str(log))
    assert out.returncode == 0, out.stderr
    assert "made by       teleop master" in out.stdout
    assert "--set channel.delay_s=0.002 --set run.seed=3" in out.stdout
    assert "scenario.toml" in out.stdout

    # The sim re-runs what the rig ran: the same scenario tree in its own log.
    sim_log = tmp_path / "again.mcap"
    res = teleop("sim", "--from-log", str(log), "--duration", "1", "--log", str(sim_log), "--json")
    assert res.returncode == 0, res.stderr
    f2, a2 = read_provenance(sim_log)
    assert f2["source"] == "teleop sim" and f2["from_log"] == str(log)
    again = loads_scenario(a2["scenario.toml"].data.decode())
    assert replace(again, base_dir=expected.base_dir, run=expected.run) == expected
    assert again.run.duration_s == 1.0


def test_late_recorder_asks_and_payloads_are_json(tmp_path: Path) -> None:
    name = rig_name("pq")
    ep_master, ep_rec = endpoint(), endpoint()
    log = tmp_path / "late.mcap"
    with rig(tmp_path) as r:
        master = r.start("master", "master", "paper_loss2", "--rig", name, "--listen", ep_master,
                         "--set=channel.loss.rate=0.1", "--start-delay", "0.2")  # fmt: skip
        wait_for_text(master, "epoch_ns", 90, "the master's epoch")
        time.sleep(0.5)  # its put of the scenario has gone by: the recorder must ask
        rec = r.start("recorder", "record", "--log", str(log), "--rig", name,
                      "--listen", ep_rec, "--connect", ep_master)  # fmt: skip

        # A plain Zenoh subscriber (what zenoh-cli does) sees JSON declared on every sample.
        conf = zenoh.Config()
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/endpoints", json.dumps([ep_master]))
        samples: list[tuple[str, str, bytes]] = []
        with zenoh.open(conf) as session:
            sub = session.declare_subscriber(f"teleop/{name}/**", zenoh.handlers.FifoChannel(1 << 16))
            time.sleep(3.0)
            replies = {
                key: [(str(x.ok.encoding), x.ok.payload.to_bytes()) for x in session.get(f"teleop/{name}/{key}")
                      if x.ok is not None]
                for key in ("epoch", "scenario")
            }  # fmt: skip
            while (s := sub.try_recv()) is not None:
                samples.append((str(s.key_expr), str(s.encoding), s.payload.to_bytes()))
            # zenoh-cli (PyPI) itself, as a user would run it on a rig: JSON lines.
            cli = subprocess.Popen(
                [str(Path(sys.executable).with_name("zenoh")), "--connect", ep_master,
                 "--cfg", "scouting/multicast/enabled:false", "subscribe", "--decoder", "json",
                 "-k", f"teleop/{name}/master/state"],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
            )  # fmt: skip
            try:
                time.sleep(3.0)
            finally:
                os.killpg(cli.pid, signal.SIGINT)
                try:
                    cli_out, cli_err = cli.communicate(timeout=10)
                except subprocess.TimeoutExpired:
                    os.killpg(cli.pid, signal.SIGKILL)
                    cli_out, cli_err = cli.communicate()
        assert rec.stop(signal.SIGINT, 30) in (0, 3), rec.stderr()
        assert master.stop(signal.SIGINT, 30) == 0, master.stderr()
    # zenoh's own log lines go to stdout too (a start-up race of its key-expression table): not ours.
    lines = [ln for ln in cli_out.splitlines() if ln.strip() and "zenoh::" not in ln]
    states = [json.loads(line) for line in lines]
    assert len(states) > 100 and all(set(st) >= {"seq", "t", "q", "qd"} for st in states), cli_err[-2000:]

    keys = {k.split("/", 2)[2] for k, _, _ in samples}
    assert {"master/state", "master/wave", "epoch"} <= keys, keys
    for key, enc, data in samples:
        assert enc == "application/json", (key, enc)
        assert isinstance(json.loads(data), dict)
    for key, got in replies.items():
        assert got, key
        for enc, data in got:
            assert enc == "application/json", (key, enc)
            assert isinstance(json.loads(data), dict)

    fields, atts = read_provenance(log)
    assert fields["source"] == "teleop master" and json.loads(fields["overrides"]) == ["channel.loss.rate=0.1"]
    assert loads_scenario(atts["scenario.toml"].data.decode()).channel.loss.rate == 0.1
