"""What one relay hop costs, taken apart: the bare-Zenoh baseline (``bench_zenoh_baseline.py``) in
variants, run alternately on an otherwise quiet machine, so each is compared side by side.

    python bench/bench_relay_hop.py [--duration 15] [--repeats 2]

Variants (ping → relay process → pong, one way, µs): the relay forwarding as is or running the rig
relay's own per-packet path (``--work core``); normal scheduling or SCHED_FIFO 10 (the rig's); TCP on
127.0.0.1 or Unix sockets. Results: ``bench/results/relay_hop.json`` (per run and the median over
runs of each variant's p50 and p99), and a summary on stdout.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
VARIANTS: dict[str, list[str]] = {
    "forward, normal, tcp": ["--work", "none"],
    "relay path, normal, tcp": ["--work", "core"],
    "forward, fifo10, tcp": ["--work", "none", "--rt-priority", "10"],
    "relay path, fifo10, tcp": ["--work", "core", "--rt-priority", "10"],
    "forward, normal, unix": ["--work", "none", "--transport", "unix"],
}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=float, default=15.0, help="seconds per run (default 15)")
    p.add_argument("--repeats", type=int, default=2, help="runs per variant, alternating (default 2)")
    p.add_argument("--out", default=str(HERE / "results" / "relay_hop.json"))
    args = p.parse_args(argv)
    runs: dict[str, list[dict[str, Any]]] = {v: [] for v in VARIANTS}
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeats):
            for name, extra in VARIANTS.items():
                out = Path(tmp) / f"{rep}.json"
                cmd = [sys.executable, str(HERE / "bench_zenoh_baseline.py"), "--duration", str(args.duration)]
                subprocess.run([*cmd, *extra, "--out", str(out)], check=True, stdout=subprocess.DEVNULL)
                r = json.loads(out.read_text())
                runs[name].append(r)
                print(f"{name:26s} p50 {r['one_way_p50_us']:6.1f}  p99 {r['one_way_p99_us']:6.1f} µs", flush=True)
    summary = {
        name: {
            "p50_us": statistics.median(r["one_way_p50_us"] for r in rs),
            "p99_us": statistics.median(r["one_way_p99_us"] for r in rs),
            "runs": len(rs),
        }
        for name, rs in runs.items()
    }
    result = {"duration_s": args.duration, "load_before": os.getloadavg()[0], "summary": summary, "runs": runs}
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
