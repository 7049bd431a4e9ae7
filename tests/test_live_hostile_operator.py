"""A hostile operator against a live rig (issue 11): a 1e300 N pulse, 55 000 tiny pulses lasting an
hour, a flood of strong ones, three 8 MB operator messages and an 8 MB wave at the relay. The slave
stays within its physical bounds, no site skips a tick, every rejected command is counted and
answered with the limit it broke, and every process exits 0. On the code before the limits the
slave went to 2.5e299 m and the master skipped thousands of ticks."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from tests.live_util import (
    alive_roles,
    endpoint,
    events,
    mesh,
    payloads,
    read_log,
    rig,
    rig_name,
    seq_gaps,
    wait_until,
)

pytestmark = [pytest.mark.live, pytest.mark.rig]

RATE_HZ = 500
MB8 = 8 * 1024 * 1024


def _big(prefix: bytes, suffix: bytes) -> bytes:
    """A valid JSON object of 8 MB: a list of 0.1s (the whole of it must be decoded to be refused)."""
    body = b"0.1, " * ((MB8 - len(prefix) - len(suffix)) // 5)
    return prefix + body + b"0.1" + suffix


def test_a_hostile_operator_cannot_throw_the_robot_or_stall_a_loop(tmp_path: Path) -> None:
    name = rig_name("h")
    router = endpoint()
    ep = {k: endpoint() for k in ("channel", "slave", "master", "recorder")}
    log_path = tmp_path / "h.mcap"
    sets = [f"--set=run.rate_hz={RATE_HZ}"]
    with rig(tmp_path) as r:
        router_p = r.start("router", "router", "--listen", router)
        rec = r.start("recorder", "record", "--log", str(log_path), "--rig", name, *mesh(ep, "recorder", router))
        chan = r.start("channel", "channel", "paper_loss2", *sets, "--rig", name, *mesh(ep, "channel", router))
        slave = r.start("slave", "slave", "paper_loss2", *sets, "--rig", name, *mesh(ep, "slave", router))
        up = [router_p, rec, chan, slave]
        wait_until(lambda: {"recorder", "channel", "slave"} <= alive_roles(router, name), 90, "rig up", 0.5, up)
        master = r.start("master", "master", "paper_loss2", *sets, "--rig", name, *mesh(ep, "master", router))
        ticking = lambda: "started" in master.stderr() and "started" in slave.stderr()  # noqa: E731
        wait_until(ticking, 90, "ticking", watch=[*up, master])
        time.sleep(1.0)

        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("connect/endpoints", json.dumps([router, ep["channel"], ep["slave"], ep["master"]]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        op_key = f"teleop/{name}/operator"
        block = zenoh.CongestionControl.BLOCK  # the test's own puts must arrive (8 MB ones too)
        with zenoh.open(conf) as z:
            time.sleep(0.5)
            z.put(op_key, b'{"kind":"pulse","amplitude":[1e300],"width_s":0.5}', congestion_control=block)
            time.sleep(0.5)
            tiny = b'{"kind":"pulse","amplitude":[1e-9],"width_s":3600}'
            t0 = time.monotonic()
            sent = 0
            while sent < 55_000:  # 55 000 in about 5 s
                for _ in range(110):
                    z.put(op_key, tiny)
                sent += 110
                time.sleep(max(0.0, t0 + sent / 11_000 - time.monotonic()))
            for _ in range(200):  # strong pulses, each within the limit: their sum is saturated
                z.put(op_key, b'{"kind":"pulse","amplitude":[40],"width_s":2}')
                time.sleep(0.001)
            for _ in range(3):
                z.put(op_key, _big(b'{"kind":"pulse","amplitude":[', b"]}"), congestion_control=block)
                time.sleep(0.2)
            z.put(f"teleop/{name}/master/wave", _big(b'{"seq":1,"t":0.002,"wave":[', b"]}"), congestion_control=block)
            time.sleep(3.0)
        assert all(p.alive() for p in (chan, slave, master, rec, router_p)), r.stderr()
        rcs = {p.name: p.stop(signal.SIGINT) for p in (master, slave, chan, rec, router_p)}
        assert all(rc == 0 for rc in rcs.values()), (rcs, r.stderr())

    log = read_log(log_path)
    stopped = {e["source"]: e["detail"] for e in events(log, name, event="stopped")}
    assert not events(log, name, event="diverged")
    for site in ("master", "slave"):  # no tick skipped, none lost, under all of it
        st = payloads(log, f"teleop/{name}/{site}/state")
        assert seq_gaps(st) == 0 and stopped[site]["skipped"] == 0, (site, stopped[site])
        assert not events(log, name, site, "skipped ticks"), site
    # The slave stayed where a robot can be: within the physical bounds (and its energy a number).
    slave_st = payloads(log, f"teleop/{name}/slave/state")
    q_s = np.array([m["q"] for m in slave_st])
    assert np.all(np.isfinite(q_s)) and np.max(np.abs(q_s)) < 1000.0, np.max(np.abs(q_s))
    assert all(isinstance(m["stored"], float) for m in slave_st)
    master_st = payloads(log, f"teleop/{name}/master/state")
    f_h = np.array([m["f_ext"] for m in master_st])
    assert np.max(np.abs(f_h)) == pytest.approx(50.0), np.max(np.abs(f_h))  # saturated at the limit
    # Every rejection counted, and answered with the limit it broke.
    op = stopped["master"]["operator"]
    assert op["rejected"]["force"] >= 1 and op["rejected"]["width"] > 1000, op
    assert op["rejected"].get("pending", 0) + op["rejected"].get("rate", 0) > 10, op
    assert op["saturated_ticks"] > 0 and op["accepted"] <= 32 + 1, op
    rejected = events(log, name, "master", "operator rejected")
    reasons = " ".join(e["detail"]["reason"] for e in rejected)
    assert "operator.force_limit_n = 50 N" in reasons and "operator.pulse_max_width_s = 10 s" in reasons, reasons
    assert 0 < rejected[-1]["detail"]["count"] <= sum(op["rejected"].values())
    # The 8 MB messages were dropped by their length, by every subscriber on the control path.
    assert stopped["master"]["bad_operator"] >= 3, stopped["master"]
    bad_op = events(log, name, "master", "bad operator message")
    assert any("bytes is longer than" in e["detail"]["reason"] for e in bad_op), bad_op
    assert stopped["channel"]["bad"] >= 1, stopped["channel"]
    assert any("bytes is longer than" in e["detail"]["reason"] for e in events(log, name, "channel", "bad packets"))


def test_a_state_beyond_the_physical_bounds_ends_the_site_in_one_line(tmp_path: Path) -> None:
    """A finite state far outside the rig (4e299 m was published for ever): ``diverged``, then one
    line naming the bound, exit 2. Here the bound is set inside the scenario's own motion (a pulse
    of 5 N at t = 1 s moves the lone master, whose peer is gone, well past 0.6 m)."""
    with rig(tmp_path) as r:
        master = r.start(
            "master", "master", "paper_loss2", f"--set=run.rate_hz={RATE_HZ}", "--set=live.q_max=0.6",
            "--set=operator.amplitude=5",
            "--rig", rig_name("b"), "--listen", endpoint(), "--duration", "30",
        )  # fmt: skip
        rc = master.wait(90)
        lines = master.stderr().strip().splitlines()
        assert rc == 2 and "Traceback" not in master.stderr(), master.stderr()
        assert lines[-1].startswith("teleop master: error: the master's state is out of bounds from t = "), lines[-1]
        assert "> live.q_max = 0.6 " in lines[-1], lines[-1]
        t = float(lines[-1].split("from t = ")[1].split(" s")[0])
        assert 1.0 < t < 30.0, t
        assert any("diverged" in ln for ln in lines[:-1]), lines  # the event, echoed before the error
