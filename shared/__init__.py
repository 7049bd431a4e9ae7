"""What the processes share, in three layers: :mod:`teleop.shared.core` (pure), :mod:`teleop.shared.runtime`
(Zenoh) and :mod:`teleop.shared.log` (MCAP)."""
