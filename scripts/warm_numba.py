"""Compile (or load from numba's cache) the simulator's and the sites' compiled code once, before the
test suite's workers start: several of them compiling the same kernels at once on two cores each wait
minutes, and a live test's site then misses its start-up deadlines.

    .venv/bin/python scripts/warm_numba.py            # both robot models, one child process each
    .venv/bin/python scripts/warm_numba.py MODEL      # one: mass | planar2r
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from types import FrameType

MODELS = {
    "mass": [],
    "planar2r": ['robot.model="planar2r"', "robot.gravity=9.81", "master.q0=[0.3, 0.6]", "slave.q0=[0.5, 0.9]"],
}


def warm(model: str) -> None:
    """Every compiled entry point the tests use, with ``model``'s types: the simulator (its kernel, the
    reference loop, the live rules), ``simulate_many`` (serial and on threads) and both sites' steps."""
    from teleop.master_site.site import MasterSite
    from teleop.scenarios import path
    from teleop.shared.core.batch import simulate_many
    from teleop.shared.core.config import load_scenario
    from teleop.shared.core.sim import simulate, simulate_reference
    from teleop.slave_site.site import SlaveSite

    s = load_scenario(path("paper_loss2"), ["run.duration_s=0.05", *MODELS[model]])
    for live in (False, True):
        simulate(s, live_rules=live)
        simulate_reference(s, live_rules=live)
    simulate_many([s, s], parallel=False)
    simulate_many([s, s], parallel=True, threads=2)
    MasterSite(s, "paper_loss2", [], 0.0).warm_up()
    SlaveSite(s).warm_up()


def main(argv: list[str]) -> int:
    if argv:
        if argv[0] not in MODELS:
            print(f"warm_numba: unknown model {argv[0]!r} (one of {', '.join(MODELS)})", file=sys.stderr)
            return 2
        warm(argv[0])
        return 0
    t0 = time.monotonic()
    kids = [subprocess.Popen([sys.executable, __file__, m]) for m in MODELS]

    def stop(signum: int, frame: FrameType | None) -> None:  # scripts/test.sh ends it when a linter fails
        for k in kids:
            k.terminate()
        sys.exit(128 + signum)

    signal.signal(signal.SIGTERM, stop)
    rcs = [k.wait() for k in kids]
    print(f"warm_numba: compiled code ready in {time.monotonic() - t0:.0f} s", file=sys.stderr)
    return max(rcs)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
