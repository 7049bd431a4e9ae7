"""The slave site of the live rig (``teleop slave``): the loop is :mod:`teleop.shared.runtime.live_site` (the one both
sites run); the environment's force is the simulator's :func:`teleop.shared.core.step.slave_env_force`."""
