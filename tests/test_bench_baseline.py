"""bench/bench_zenoh_baseline.py runs end to end (three real processes on loopback, real Zenoh) and
writes its result; with ``--work core`` the packets really go through the rig relay's path (they
arrive carrying its L), without it they arrive as sent. No timing is asserted."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from tests.cli_util import run

pytestmark = pytest.mark.live

BENCH = Path(__file__).resolve().parent.parent / "bench" / "bench_zenoh_baseline.py"


@pytest.mark.parametrize(("work", "transport"), [("none", "tcp"), ("core", "tcp"), ("none", "unix")])
def test_baseline_runs_and_measures(tmp_path: Path, work: str, transport: str) -> None:
    out = tmp_path / "baseline.json"
    argv = [sys.executable, str(BENCH), "--rate-hz", "200", "--duration", "1.5", "--work", work]
    proc = run([*argv, "--transport", transport, "--out", str(out)], timeout=90)
    assert proc.returncode == 0, proc.stderr
    r = json.loads(out.read_text())
    assert r["sent"] >= 250 and r["received"] >= 0.95 * r["sent"], r
    assert r["received_with_level"] == (r["received"] if work == "core" else 0)
    assert 0 < r["one_way_p50_us"] <= r["one_way_p99_us"] < 1e6
    assert r["half_rtt_p50_us"] > 0


@pytest.mark.parametrize("null", [True, False])
def test_null_relay_forwards_as_it_came(tmp_path: Path, null: bool) -> None:
    """``bench_rig.py --null-relay`` puts bench/null_relay on the rig's PYTHONPATH: the real `teleop
    channel` process then forwards each wave unchanged but for ``"L": 1.0`` (the floor any relay could
    reach). Without it, the same process applies the scenario's loss (here Bernoulli, p = 0.5, in scale
    mode: half the packets go on with L = 0)."""
    import os
    import time

    import zenoh

    from teleop.shared.core.messages import encode
    from teleop.shared.runtime.epoch import Epoch
    from teleop.shared.runtime.ports import free_port
    from tests.live_util import Proc, rig_name, wait_until

    name, ep = rig_name("null"), f"tcp/127.0.0.1:{free_port()}"
    env = dict(os.environ)
    if null:
        env["PYTHONPATH"] = str(BENCH.parent / "null_relay")
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([ep]))
    got: list[bytes] = []
    rate = 200.0
    epoch = Epoch(time.time_ns(), rate, 1)
    argv = [sys.executable, "-m", "teleop.cli", "channel", "paper_loss2", f"--set=run.rate_hz={rate:g}"]
    argv += ["--set=channel.loss.model=bernoulli", "--set=channel.loss.p=0.5"]  # L = 0 for half, at any t
    with zenoh.open(conf) as z:
        z.declare_queryable(f"teleop/{name}/epoch", lambda q: q.reply(q.key_expr, epoch.to_bytes()))
        z.declare_subscriber(f"teleop/{name}/channel/to_slave", lambda smp: got.append(smp.payload.to_bytes()))
        chan = Proc("channel", [*argv, "--rig", name, "--connect", ep], tmp_path, env=env)
        try:
            wait_until(lambda: "started" in chan.stderr(), 90, "the relay", 0.2, [chan])
            sent: dict[int, bytes] = {}
            k = -1
            while len(sent) < 200:  # each packet made at the rig clock's tick (a loaded host sleeps long)
                k = max(k + 1, round((time.time_ns() - epoch.epoch_ns) / 1e9 * rate))
                sent[k] = encode({"seq": k, "t": k / rate, "wave": [0.5]})
                z.put(f"teleop/{name}/master/wave", sent[k])
                time.sleep(1 / rate)
            wait_until(lambda: len(got) >= 150, 10, "the forwarded waves", 0.1, [chan])
        finally:
            assert chan.stop() == 0, chan.stderr()
    forwarded = [json.loads(b) for b in got]
    if null:
        assert all(b == sent[json.loads(b)["seq"]][:-1] + b',"L":1.0}' for b in got)
    else:
        scaled = [m for m in forwarded if m["L"] != 1.0]  # scale mode: a lost packet goes on as L = 0
        assert 0.3 * len(forwarded) < len(scaled) < 0.7 * len(forwarded)
        assert all(m["L"] == 0.0 and m["wave"] == [0.0] for m in scaled)
