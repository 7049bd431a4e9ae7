"""The slave site of the live rig (``teleop slave``): the loop is :mod:`shared.live_site` (the one both
sites run); the environment's force is the simulator's :func:`shared.step.slave_env_force`."""
