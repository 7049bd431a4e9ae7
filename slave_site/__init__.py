"""The slave site of the live rig (``teleop slave``): the loop is :mod:`teleop.shared.runtime.live_site` (the one both
sites run); what only the slave has is its role, :class:`teleop.slave_site.site.SlaveSite`: the environment
(the simulator's :func:`teleop.shared.core.step.slave_env_force`), the master's epoch it waits for and follows,
and ``reset`` as its only operator command."""
