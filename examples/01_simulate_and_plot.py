"""Simulate a shipped scenario and plot master and slave positions.

Loads ``sim_loss2`` (the paper's Fig. sim4 setting: the slave starts 0.5 m from the master, and the
channel scales every wave by L = 0 in a 0.2 s window at the start of each 10 s period), runs the
offline simulator for 12 s, and draws q_m and q_s above the factor L the channel applied to the
master's waves.

    python examples/01_simulate_and_plot.py [out.png]
"""

import sys

import numpy as np
from matplotlib.figure import Figure

from teleop import scenarios
from teleop.shared.core.config import load_scenario
from teleop.shared.core.sim import simulate

out_path = sys.argv[1] if len(sys.argv) > 1 else "simulate_and_plot.png"

# A shipped scenario by name; overrides use the same dotted keys as `teleop sim --set`.
scenario = load_scenario(scenarios.path("sim_loss2"), ["run.duration_s=12.0"])
res = simulate(scenario)  # every signal of every tick, as numpy arrays

q_m, q_s = res.q_m[:, 0], res.q_s[:, 0]  # one joint: the 1-DOF mass robot, metres
rms_m = float(np.sqrt(np.mean((q_m - q_s) ** 2)))
print(f"scenario: {scenario.title}")
print(f"ticks = {res.t.shape[0]}")
print(f"final_q_m = {q_m[-1]:.12g}")
print(f"final_q_s = {q_s[-1]:.12g}")
print(f"rms_tracking_error_m = {rms_m:.12g}")

fig = Figure(figsize=(8, 5), layout="constrained")
ax_q, ax_l = fig.subplots(2, 1, sharex=True, height_ratios=[3, 1])
ax_q.plot(res.t, q_m, label="q_m (master)")
ax_q.plot(res.t, q_s, label="q_s (slave)")
ax_q.set_ylabel("position [m]")
ax_q.legend()
ax_l.plot(res.t, res.to_slave.factor, color="tab:red")  # L applied to each packet (seq = tick)
ax_l.set_ylabel("L to slave")
ax_l.set_xlabel("t [s]")
fig.savefig(out_path, dpi=100)
print(f"wrote {out_path}")
