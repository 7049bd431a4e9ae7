"""One tick of the control law by hand, on explicit numbers.

Each site reads the newest wave it received, forms its passive output r = q̇ + λq, couples to the
channel (the master solves for the wave u_m it sends, the slave for v_s), adds the preliminary
feedback τ = −λ M q̇ − λ C q + g + τ̄ and integrates over one tick. The live processes and the
simulator call these same functions (docs/design.md §1, §6). Prints one ``name = value`` per line.

    python examples/02_one_tick_by_hand.py
"""

import math

import numpy as np

from teleop.shared.core import robots
from teleop.shared.core.config import ControlCfg, EnvironmentCfg, RobotCfg
from teleop.shared.core.step import ENV_FREE, environment_params, site_tick
from teleop.shared.core.wave import force_flow_from_waves, master_coupling, slave_coupling


def show(**values: np.ndarray | float) -> None:
    """Print ``name = value`` for each (one joint: the first entry of a vector)."""
    for name, value in values.items():
        print(f"{name} = {float(np.ravel(value)[0]):.12g}")


ctl = ControlCfg()  # b = 1.2, λ = 1, K_m = K_s = b (no reflection)
p = robots.params(RobotCfg())  # the 1-DOF mass robot, M = 1 kg
dt_s = 1e-3
q_m, qd_m, v_m = np.array([0.0]), np.array([0.2]), np.array([0.1])  # master state, wave received
q_s, qd_s, u_s = np.array([0.5]), np.array([0.0]), np.array([0.3])  # slave state, wave received
f_h = np.array([0.5])  # the operator's force on the master, N
show(b=ctl.b, lam=ctl.lam, k_m=ctl.k_m, k_s=ctl.k_s, M=p[1], dt_s=dt_s)
show(q_m=q_m, qd_m=qd_m, v_m=v_m, f_h=f_h, q_s=q_s, qd_s=qd_s, u_s=u_s)

# The coupling to the channel, each site on its own.
r_m, r_s = qd_m + ctl.lam * q_m, qd_s + ctl.lam * q_s
u_m, f_md, r_md = master_coupling(r_m, v_m, ctl.b, ctl.k_m)
v_s, f_sd, r_sd = slave_coupling(r_s, u_s, ctl.b, ctl.k_s)
show(r_m=r_m, u_m=u_m, F_md=f_md, r_md=r_md)
show(r_s=r_s, v_s=v_s, F_sd=f_sd, r_sd=r_sd)
show(sqrt_b_half_r_m=math.sqrt(ctl.b / 2) * r_m)  # K_m = b: u_m collapses to √(b/2) r_m

# The master's port in force/flow terms: F r = (u² − v²)/2, the power into the channel.
f_port, r_port = force_flow_from_waves(u_m, v_m, ctl.b)
show(port_power_W=f_port * r_port, wave_power_W=(u_m**2 - v_m**2) / 2)

# The whole tick of each site: τ, outgoing wave, r, then (q, q̇) one tick later. The master has no
# environment; the slave touches a spring–damper at rest at 0.
env_kind, env_p = environment_params(EnvironmentCfg(kind="msd", damping=0.5, stiffness=0.5))
tau_m, u_m_sent, _, q_m1, qd_m1 = site_tick(
    p, q_m, qd_m, v_m, f_h, 0.0, ctl.lam, ctl.b, ctl.k_m, True, dt_s, ENV_FREE, env_p
)
tau_s, v_s_sent, _, q_s1, qd_s1 = site_tick(
    p, q_s, qd_s, u_s, np.zeros(1), 0.0, ctl.lam, ctl.b, ctl.k_s, False, dt_s, env_kind, env_p
)
show(tau_m=tau_m, u_m_sent=u_m_sent, q_m_next=q_m1, qd_m_next=qd_m1)
show(tau_s=tau_s, v_s_sent=v_s_sent, q_s_next=q_s1, qd_s_next=qd_s1)
