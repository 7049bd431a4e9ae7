"""Write a simulation to an MCAP log, then read it back and summarise it.

``write_log`` writes every topic of the data contract at every tick (docs/contract.md), the same
topics a live rig's recorder writes; ``load_log`` reads any such log into one numpy column per JSON
field. The summary printed here comes from the file alone, not from the simulation.

    python examples/04_read_a_log.py [out.mcap]
"""

import sys

import numpy as np

from teleop import scenarios
from teleop.shared.core.config import load_scenario
from teleop.shared.core.sim import simulate
from teleop.shared.log.logdata import aligned_positions, load_log
from teleop.shared.log.simlog import write_log

log_path = sys.argv[1] if len(sys.argv) > 1 else "read_a_log.mcap"

scenario_file = scenarios.path("sim_loss2")
res = simulate(load_scenario(scenario_file, ["run.duration_s=2.0"]))
n_written = write_log(res, log_path, rig="sim", scenario_path=str(scenario_file))
print(f"wrote {log_path}: {n_written} messages")

log = load_log(log_path)
print(f"size_bytes = {log.size_bytes}")
print(f"messages = {sum(log.message_counts.values())}")
print(f"rigs = {','.join(log.rigs)}")
for topic in sorted(log.streams):
    print(f"  {topic}: {len(log.streams[topic])} messages")

rig = log.rig("sim")
master, stats = rig.get("master/state"), rig.get("channel/stats")
assert master is not None and stats is not None
print(f"master_states = {len(master)}")
print(f"t_span_s = {master.t[0]:.3f} .. {master.t[-1]:.3f}")
aligned = aligned_positions(rig)  # (t, q_m, q_s) on the master's ticks
assert aligned is not None
_, q_m, q_s = aligned
print(f"rms_tracking_error_m = {float(np.sqrt(np.mean((q_m - q_s) ** 2))):.12g}")
print(f"final_delivered = {int(stats.num('delivered')[-1])}")
print(f"final_lost = {int(stats.num('lost')[-1])}")
print(f"final_energy_J = {stats.num('energy')[-1]:.12g}")
