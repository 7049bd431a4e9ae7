"""How a rig is drawn, the same in the dashboard (dashboard/scene.py) and in Foxglove
(shared/log/foxglove.py): colours, the ``mass`` layout and where the planar arms stand."""

from __future__ import annotations

__all__ = [
    "CART",
    "ENV_RGB",
    "GHOST_RGB",
    "LINK_LOST",
    "LINK_OK",
    "MASTER_RGB",
    "RAIL_HALF",
    "SLAVE_RGB",
    "Z_M",
    "Z_S",
    "arm_base_x",
]

MASTER_RGB = (235, 140, 40)
SLAVE_RGB = (50, 120, 220)
GHOST_RGB = (120, 170, 250)
ENV_RGB = (90, 90, 90)
LINK_OK = (40, 180, 80)
LINK_LOST = (235, 40, 40)

# mass: the master's cart rides at z = Z_M, the slave's at Z_S, on rails of half-length RAIL_HALF (m)
Z_M, Z_S = 0.55, -0.55
CART = (0.3, 0.25, 0.2)  # cart size (x, y, z), m
RAIL_HALF = 2.6


def arm_base_x(l1: float, l2: float) -> float:
    """planar2r: distance of each arm's base from the origin (master at −x, slave at +x), so the two
    workspaces just touch."""
    return l1 + l2 + 0.2
