"""bench/bench_zenoh_baseline.py runs end to end (three real processes on loopback, real Zenoh) and
writes its result; with ``--work core`` the packets really go through the rig relay's path (they
arrive carrying its L), without it they arrive as sent. No timing is asserted."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from tests.cli_util import run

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
