"""The master site of the live rig (``teleop master``): the loop is :mod:`teleop.shared.runtime.live_site` (the one
both sites run); what only the master has is its role, :class:`teleop.master_site.site.MasterSite`: the
operator's force and commands (:mod:`teleop.master_site.operator`), the rig's epoch it founds or joins and
announces, and the scenario it serves with its provenance."""
