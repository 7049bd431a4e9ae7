"""Provenance: the resolved scenario written back as TOML (round trip over every shipped scenario and
hypothesis-chosen overrides), carried by sim logs as an attachment, re-run by ``teleop sim --from-log``
and printed by ``teleop inspect``."""

from __future__ import annotations

import copy
import json
import tomllib
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from teleop.scenarios import shipped
from teleop.shared.core.config import (
    ConfigError,
    Scenario,
    load_raw,
    load_scenario,
    loads_scenario,
    parse_scenario,
    scenario_toml,
)

SHIPPED = shipped()


def _round_trip(s: Scenario) -> Scenario:
    return loads_scenario(scenario_toml(s), base_dir=s.base_dir)


@pytest.mark.parametrize("name,path", SHIPPED, ids=[n for n, _ in SHIPPED])
def test_every_shipped_scenario_round_trips(name: str, path: Path) -> None:
    s = load_scenario(path)
    assert _round_trip(s) == s
    # Read from anywhere else, it is the same scenario too (base_dir matters only for a trace file).
    assert replace(loads_scenario(scenario_toml(s), base_dir="/"), base_dir=s.base_dir) == s


def test_the_toml_carries_every_field() -> None:
    """A change of any one field shows in the document (a field the writer skipped would not)."""
    s = load_scenario(SHIPPED[0][1])
    base = tomllib.loads(scenario_toml(s))
    changed = replace(s, channel=replace(s.channel, loss=replace(s.channel.loss, loss_bad=0.5)))
    assert (
        tomllib.loads(scenario_toml(changed))["channel"]["loss"]["loss_bad"]
        == 0.5
        != base["channel"]["loss"]["loss_bad"]
    )
    assert _round_trip(changed) == changed


def test_a_trace_file_is_written_as_an_absolute_path(tmp_path: Path) -> None:
    trace = tmp_path / "hand.csv"
    trace.write_text("0.0,0.0\n1.0,0.5\n")
    sc = tmp_path / "s.toml"
    sc.write_text('[operator]\nkind = "trace"\nfile = "hand.csv"\n')
    s = load_scenario(sc)
    doc = tomllib.loads(scenario_toml(s))
    assert doc["operator"]["file"] == str(trace.resolve())
    back = loads_scenario(scenario_toml(s), base_dir="/")
    assert back.input_files == [trace.resolve()]


# Any text a TOML file can hold (not lone surrogates), with the characters a TOML string must escape
# drawn often.
_TEXT = st.text(
    st.one_of(st.sampled_from('"\\\n\t\r\x00\x08\x1b\x7f\u2028é😀'), st.characters(exclude_categories=["Cs"])),
    max_size=40,
)
_FIELDS: dict[tuple[str, ...], st.SearchStrategy[Any]] = {
    ("title",): _TEXT,
    ("description",): _TEXT,
    ("run", "seed"): st.integers(0, 2**63 - 1),
    ("run", "duration_s"): st.floats(0.01, 100.0),
    ("control", "b"): st.floats(1e-3, 1e3),
    ("control", "lam"): st.floats(0.0, 10.0),
    ("control", "k_m"): st.floats(1e-3, 1e3),
    ("channel", "delay_s"): st.floats(0.0, 2.0),
    ("channel", "on_missing"): st.sampled_from(["zero", "hold"]),
    ("channel", "reorder"): st.booleans(),
    ("channel", "loss", "rate"): st.floats(0.0, 0.99),
    ("channel", "loss", "phase_s"): st.floats(-100.0, 100.0),
    ("channel", "loss", "terms"): st.integers(1, 200),
    ("environment", "stiffness"): st.floats(0.0, 1e4),
    ("environment", "position"): st.floats(-5.0, 5.0),
    ("slave", "q0"): st.lists(st.floats(-5.0, 5.0), min_size=1, max_size=1),
    ("operator", "amplitude"): st.floats(-50.0, 50.0),
    ("operator", "frequency_hz"): st.floats(0.0, 10.0),
    ("live", "watchdog_ms"): st.floats(1.0, 1000.0),
}


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    name_path=st.sampled_from(SHIPPED),
    chosen=st.dictionaries(st.sampled_from(sorted(_FIELDS)), st.none(), max_size=8).flatmap(
        lambda d: st.fixed_dictionaries({k: _FIELDS[k] for k in d})
    ),
)
def test_round_trip_with_overrides(name_path: tuple[str, Path], chosen: dict[tuple[str, ...], Any]) -> None:
    raw = copy.deepcopy(load_raw(name_path[1]))
    for keys, v in chosen.items():
        node = raw
        for k in keys[:-1]:
            node = node.setdefault(k, {})
        node[keys[-1]] = v
    try:
        s = parse_scenario(raw, base_dir=str(name_path[1].parent))
    except ConfigError:  # (a combination the scenario refuses, e.g. one q0 entry for two joints)
        assume(False)
        raise
    assert _round_trip(s) == s


def test_overrides_on_the_toml_apply() -> None:
    s = load_scenario(SHIPPED[0][1])
    t = loads_scenario(scenario_toml(s), ["channel.loss.rate=0.1", 'title="x"'], base_dir=s.base_dir)
    assert t.channel.loss.rate == 0.1 and t.title == "x"
    assert json.dumps(t.channel.loss.rate) == "0.1"


# ---------------------------------------------------------------- sim logs and --from-log


def _states(path: Path) -> dict[str, list[bytes]]:
    """The raw payloads of the state topics, in file order."""
    return {t: [m[2] for m in ms] for t, ms in _messages(path).items() if t.endswith("/state")}


def _messages(path: Path) -> dict[str, list[tuple[int, int, bytes]]]:
    """(log_time, publish_time, payload) of every message, per topic, in file order."""
    from mcap.reader import make_reader

    out: dict[str, list[tuple[int, int, bytes]]] = {}
    with open(path, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages():
            out.setdefault(ch.topic, []).append((m.log_time, m.publish_time, m.data))
    return out


def test_sim_log_provenance_and_from_log_reproduces_it(tmp_path: Path) -> None:
    """The commands run in this process (tests/cli_util.py's ``teleop_main``): this is about what they write."""
    from teleop.shared.log.mcaplog import read_provenance
    from tests.cli_util import teleop_main

    first, again, plain = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    sets = ["--set", "channel.loss.rate=0.1", "--set", "channel.on_missing=hold"]
    r = teleop_main("sim", "paper_loss2", *sets, "--duration", "3", "--rig", "pv", "--live-rules", "--log", str(first))
    assert r.returncode == 0, r.stderr
    fields, atts = read_provenance(first)
    assert fields["source"] == "teleop sim" and fields["scenario"] == "paper_loss2"
    assert json.loads(fields["overrides"]) == ["channel.loss.rate=0.1", "channel.on_missing=hold", "run.duration_s=3.0"]
    assert fields["receiver_rules"] == "live" and fields["rig"] == "pv"
    for key in ("teleop_version", "zenoh", "mcap", "numpy", "python", "host", "started", "started_ns"):
        assert fields[key], key
    s = loads_scenario(atts["scenario.toml"].data.decode())
    assert (s.channel.loss.rate, s.channel.on_missing, s.run.duration_s) == (0.1, "hold", 3.0)

    r = teleop_main("sim", "--from-log", str(first), "--log", str(again))
    assert r.returncode == 0, r.stderr
    a, b = _states(first), _states(again)
    assert set(a) == {"teleop/pv/master/state", "teleop/pv/slave/state"}
    assert a == b  # every q, byte for byte (same rig name, receiver rules and scenario)
    assert _messages(first) == _messages(again)  # and every message, at the same log times
    f2, a2 = read_provenance(again)
    assert f2["from_log"] == str(first) and f2["receiver_rules"] == "live"
    assert a2["scenario.toml"].data == atts["scenario.toml"].data

    # Without the overrides the q series differ: the comparison above can fail.
    r = teleop_main("sim", "paper_loss2", "--duration", "3", "--rig", "pv", "--live-rules", "--log", str(plain))
    assert r.returncode == 0, r.stderr
    assert _states(plain) != a

    out = teleop_main("inspect", str(first))
    assert out.returncode == 0, out.stderr
    assert "--set channel.loss.rate=0.1 --set channel.on_missing=hold" in out.stdout
    assert "scenario.toml" in out.stdout
    js = json.loads(teleop_main("inspect", str(first), "--json").stdout)
    assert js["provenance"]["overrides"][0] == "channel.loss.rate=0.1"
    assert js["provenance"]["attachments"]["scenario.toml"]["media_type"] == "application/toml"


@pytest.mark.live
def test_from_log_errors_are_one_line(tmp_path: Path) -> None:
    from tests.cli_util import teleop

    old = tmp_path / "old.mcap"
    r = teleop("sim", "paper_loss2", "--duration", "0.05", "--log", str(old))
    assert r.returncode == 0, r.stderr
    for argv, needle in (
        (["sim", "paper_loss2", "--from-log", str(old)], "not both"),
        (["sim"], "give a SCENARIO"),
        (["sim", "--from-log", str(tmp_path / "none.mcap")], "no such log"),
        (["sim", "--from-log", str(tmp_path)], "cannot read its provenance"),
        (["sim", "--from-log", str(old), "--set", "channel.loss.rate=2"], "channel.loss.rate"),
    ):
        r = teleop(*argv)
        assert r.returncode == 2, (argv, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1 and needle in r.stderr, (argv, r.stderr)


@pytest.mark.live
def test_a_log_without_provenance_is_named(tmp_path: Path) -> None:
    from teleop.shared.core.config import load_scenario as load
    from teleop.shared.core.sim import simulate
    from teleop.shared.log.simlog import write_log
    from tests.cli_util import teleop

    old = tmp_path / "old.mcap"
    write_log(simulate(load(SHIPPED[0][1], ["run.duration_s=0.05"])), old)
    r = teleop("sim", "--from-log", str(old))
    assert r.returncode == 2 and "carries no scenario.toml attachment" in r.stderr, r.stderr
    out = teleop("inspect", str(old))
    assert out.returncode == 0 and "origin          not recorded" in out.stdout


def test_both_writers_lay_out_provenance_alike(tmp_path: Path) -> None:
    """The bulk writer writes the provenance record and attachment exactly where, and as, mcap's
    Writer does (LogWriter): the files are byte-identical."""
    from teleop.shared.core.config import load_scenario as load
    from teleop.shared.core.sim import simulate
    from teleop.shared.log import provenance
    from teleop.shared.log.mcaplog import read_provenance
    from teleop.shared.log.simlog import write_log, write_log_stream

    s = load(SHIPPED[0][1], ["run.duration_s=0.2"])
    res = simulate(s)
    pv = provenance.build(s, "teleop sim", "x", ["run.duration_s=0.2"], {"rig": "t"})
    write_log(res, tmp_path / "bulk.mcap", rig="t", provenance=pv, chunk_size=8 << 10)
    write_log_stream(res, tmp_path / "stream.mcap", rig="t", provenance=pv, chunk_size=8 << 10)
    assert (tmp_path / "bulk.mcap").read_bytes() == (tmp_path / "stream.mcap").read_bytes()
    fields, atts = read_provenance(tmp_path / "bulk.mcap")
    assert fields == pv.metadata and atts["scenario.toml"].data == scenario_toml(s).encode()


def test_recover_keeps_the_provenance(tmp_path: Path) -> None:
    from teleop.recorder.node import recover
    from teleop.shared.core.config import load_scenario as load
    from teleop.shared.core.sim import simulate
    from teleop.shared.log import provenance
    from teleop.shared.log.mcaplog import read_provenance
    from teleop.shared.log.simlog import write_log

    s = load(SHIPPED[0][1], ["run.duration_s=0.2"])
    pv = provenance.build(s, "teleop sim", "x", [])
    src, dst = tmp_path / "src.mcap", tmp_path / "dst.mcap"
    write_log(simulate(s), src, provenance=pv)
    rep = recover(src, dst)
    assert rep.complete
    assert read_provenance(dst) == read_provenance(src)
