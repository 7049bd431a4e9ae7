"""The master site of the live rig (``teleop master``): the loop is :mod:`shared.live_site` (the one
both sites run); what only the master has is here: the operator's force (:mod:`master_site.operator`)."""
