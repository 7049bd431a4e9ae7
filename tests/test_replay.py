"""``teleop replay``: a sim log replays bit for bit; a real live run (with a dashboard pulse and the hand
put on its bus) replays with nothing changed to within the sim-vs-rig agreement, and with more loss
its tracking error grows; bad input is one line, exit 2."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from teleop.analysis.replay import per_tick_force
from teleop.scenarios import path as scenario_path
from teleop.shared.core.config import load_scenario
from tests.cli_util import teleop, teleop_main
from tests.live_util import endpoint, payloads, read_log, rig, rig_name, sim_agreement, wait_until


def _json(d: Path) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads((d / "replay.json").read_text())
    return doc


def _q(log: dict[str, Any], rig_: str, site: str) -> tuple[np.ndarray, np.ndarray]:
    st = payloads(log, f"teleop/{rig_}/{site}/state")
    return np.array([m["seq"] for m in st]), np.array([m["q"] for m in st])


def test_per_tick_force_holds_each_sample() -> None:
    f = per_tick_force(np.array([0, 1, 4, 2]), np.array([[1.0], [2.0], [5.0], [np.nan]]), 6)
    assert f[:, 0].tolist() == [1.0, 2.0, 2.0, 2.0, 5.0, 5.0]  # a NaN sample is skipped, gaps held
    assert per_tick_force(np.array([3]), np.array([[1.0]]), 5)[:, 0].tolist() == [0, 0, 0, 1, 1]


def test_a_sim_log_replays_bit_for_bit(tmp_path: Path) -> None:
    """The replay of a ``teleop sim`` log with nothing changed is the run itself: every q of both sites
    equal to the last bit (the recorded F_h is the simulator's, JSON round-trips floats exactly). The
    commands run in this process (tests/cli_util.py's ``teleop_main``): this is about what they compute."""
    log = tmp_path / "s.mcap"
    r = teleop_main(
        "sim", "sim_waves", "--set", "run.duration_s=6", "--set", "channel.loss.rate=0.1", "--log", str(log)
    )
    assert r.returncode == 0, r.stderr
    r = teleop_main("replay", str(log), "--out", str(tmp_path / "o"))
    assert r.returncode == 0, r.stderr
    assert "RMS difference 0 (0 of its motion, max 0; same packet at 100.00%" in r.stdout, r.stdout
    doc = _json(tmp_path / "o")
    assert doc["receiver_rules"] == "lockstep" and doc["ticks"] == 6000
    rec, rep = doc["metrics"]["recorded"], doc["metrics"]["replay"]
    assert rec == rep, (rec, rep)
    a, b = read_log(log), read_log(tmp_path / "o" / "replay.mcap")
    for site in ("master", "slave"):
        seq_a, q_a = _q(a, "sim", site)
        seq_b, q_b = _q(b, "replay", site)
        assert np.array_equal(seq_a, seq_b) and np.array_equal(q_a, q_b), site
    # Changing the channel changes the run: more loss, larger tracking error (sim_waves' moving master).
    r = teleop_main("replay", str(log), "--set", "channel.loss.rate=0.3", "--out", str(tmp_path / "o2"))
    assert r.returncode == 0, r.stderr
    m = _json(tmp_path / "o2")["metrics"]
    assert m["replay --set"]["rms_error"] > 1.03 * m["replay"]["rms_error"], m
    assert m["replay"] == rec


@pytest.mark.live
def test_bad_input_is_one_line(tmp_path: Path) -> None:
    log = tmp_path / "s.mcap"
    assert teleop_main("sim", "paper_loss2", "--set", "run.duration_s=1", "--log", str(log)).returncode == 0
    other = tmp_path / "other_rate.toml"  # the log's scenario at another rate: not what it ran
    other.write_text(scenario_path("paper_loss2").read_text().replace("rate_hz = 1000", "rate_hz = 500"))
    for args, text in (
        (["--set", "operator.amplitude=[2.0]"], "--set operator.amplitude=[2.0]: a replay keeps the recorded"),
        (["--set", "run.rate_hz=500"], "--set run.rate_hz=500: a replay keeps"),
        (["--set", "channel.loss.rate=2"], "channel.loss.rate: must be in [0, 1)"),
        (["--scenario", str(other)], "its ticks are at 1000 Hz, the scenario's run.rate_hz is 500"),
        (["--rig", "nope"], "no rig 'nope' in this log"),
    ):
        r = teleop("replay", str(log), *args)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, (args, r.stderr)
        assert text in r.stderr, (args, r.stderr)
    r = teleop("replay", str(tmp_path / "missing.mcap"))
    assert r.returncode == 2 and "no such file" in r.stderr, r.stderr


@pytest.mark.live
def test_a_log_without_its_scenario_needs_scenario(tmp_path: Path) -> None:
    """A log that does not carry its scenario (no provenance) is replayed with ``--scenario``, and
    without it refused in one line that says so."""
    from teleop.shared.core.sim import simulate
    from teleop.shared.log.simlog import write_log

    s = load_scenario(scenario_path("paper_loss2"), ["run.duration_s=2"])
    log = tmp_path / "bare.mcap"
    write_log(simulate(s), log)
    r = teleop("replay", str(log))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "carries no scenario.toml" in r.stderr and "--scenario NAME|FILE" in r.stderr, r.stderr
    r = teleop("replay", str(log), "--scenario", "paper_loss2")
    assert r.returncode == 0, r.stderr
    assert "scenario from --scenario paper_loss2" in r.stdout and "RMS difference 0 (0 of its motion" in r.stdout


@pytest.mark.live
def test_a_live_run_replays_and_more_loss_tracks_worse(tmp_path: Path) -> None:
    """6 s of ``teleop up paper_loss2`` at 1 kHz, with a dashboard-style pulse and the hand (a spring to a
    target) put on its operator topic mid-run. Replayed with nothing changed, both sites' q agree with
    the recording as closely as ``teleop sim`` agrees with the rig: RMS difference below 1 % of the
    motion when 99 % of the ticks used the replay's packet (measured 0.1 %), looser on a machine that
    kept worse time (tests/live_util.assert_agrees' tiers); with α/T = 0.2 instead of 0.02 the slave is
    cut off for 2 s and the tracking error grows."""
    import zenoh

    name = rig_name("rp")
    router = endpoint()
    log = tmp_path / "live.mcap"
    with rig(tmp_path) as r:
        up = r.start("up", "up", "paper_loss2", "--log", str(log), "--no-dashboard", "--rig", name,
                     "--duration", "6", "--router-listen", router)  # fmt: skip
        wait_until(lambda: "all processes are up" in up.stderr(), 90, "the rig", watch=[up])
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([router]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        with zenoh.open(conf) as z:
            key = f"teleop/{name}/operator"
            time.sleep(0.8)
            z.put(key, b'{"kind":"pulse","amplitude":[-2.0],"width_s":0.4}')
            time.sleep(0.8)
            z.put(key, b'{"kind":"handle","target":[0.4],"active":true}')
            time.sleep(0.6)
            z.put(key, b'{"kind":"handle","target":[0.4],"active":false}')
        assert up.wait(120) == 0, r.stderr()
    # The applied F_h holds the pulse and the hand as well as the scripted pulse (1 N, 1–2 s).
    f = np.array([m["f_ext"][0] for m in payloads(read_log(log), f"teleop/{name}/master/state")])
    s = load_scenario(scenario_path("paper_loss2"))
    assert (f < -1.0).sum() > 300, "the -2 N pulse is not in the log's F_h"
    assert np.unique(np.round(f, 9)).size > 100, "the hand's spring force is not in the log's F_h"
    assert s.operator.kind == "pulse"

    out = tmp_path / "same"
    r1 = teleop_main("replay", str(log), "--scenario", "paper_loss2", "--out", str(out))
    assert r1.returncode == 0, r1.stderr
    print(r1.stdout)
    doc = _json(out)
    assert doc["receiver_rules"] == "live" and doc["ticks"] >= 5990
    for site, a in doc["agreement"].items():
        on_time = a["same_packet"]
        tol = 0.01 if on_time >= 0.99 else 0.03 if on_time >= 0.95 else 0.1 if on_time >= 0.8 else 0.5
        if on_time < 0.8:
            print(f"note: {site} used the replay's packet at only {on_time:.0%} of its ticks (machine busy)")
        assert a["relative"] < tol, (site, a)
    rec, rep = doc["metrics"]["recorded"], doc["metrics"]["replay"]
    assert rep["rms_error"] == pytest.approx(rec["rms_error"], rel=0.05), (rec, rep)
    # teleop sim of the scenario (its scripted pulse only) is far off: the pulse and the hand made the run.
    sim = sim_agreement(read_log(log), name, [], 6.0, live_rules=True)
    print("teleop sim (scripted F_h only) vs the recording:", sim)
    for site in ("master", "slave"):
        assert doc["agreement"][site]["rms"] < 0.1 * sim[site]["rms"], (site, doc["agreement"][site], sim[site])

    out2 = tmp_path / "loss"
    r2 = teleop_main(
        "replay", str(log), "--scenario", "paper_loss2", "--set", "channel.loss.rate=0.2", "--out", str(out2)
    )
    assert r2.returncode == 0, r2.stderr
    print(r2.stdout)
    m = _json(out2)["metrics"]
    assert m["replay --set"]["lost_fraction"] > 5 * m["recorded"]["lost_fraction"], m
    assert m["replay --set"]["rms_error"] > 1.03 * m["recorded"]["rms_error"], m
    assert m["replay --set"]["rms_error"] > 1.03 * m["replay"]["rms_error"], m
