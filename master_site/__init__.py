"""The master site of the live rig (``teleop master``): the loop is :mod:`teleop.shared.runtime.live_site` (the one
both sites run); what only the master has is here: the operator's force (:mod:`teleop.master_site.operator`)."""
