"""The 3D scene: master and slave side by side, the ghost, the channel link, the environment, the hand.

World frame: z up, the robots move in the x–z plane (task x → world x, task y → world z) and the
camera looks along +y. ``mass``: two carts on rails, master above slave, so equal positions line up
vertically; the slave's rail carries the environment (spring and damper to a fixed wall for ``msd``,
a wall face for ``wall``). ``planar2r``: two arms with bases side by side. The ghost (where the slave
thinks the master is, :class:`teleop.dashboard.model.ImpliedMaster`) is drawn translucent over the master.
The link from master to slave is green while packets get through and flashes red while they are lost.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from teleop.dashboard.model import RigInfo
from teleop.shared.core.scene_style import (
    CART,
    ENV_RGB,
    GHOST_RGB,
    LINK_LOST,
    LINK_OK,
    MASTER_RGB,
    RAIL_HALF,
    SLAVE_RGB,
    Z_M,
    Z_S,
    arm_base_x,
)

__all__ = [
    "CAMERA_FOV_DEG",
    "CAMERA_MASS",
    "HAND_ABOVE_CART",
    "HAND_SCALE",
    "Frame",
    "RigScene",
    "camera_arm",
    "spring_points",
]

Vec = NDArray[np.float64]

STOPPED_RGB = (150, 150, 150)
LINK_LOST_DIM = (110, 25, 25)
HAND_RGB = (250, 200, 40)
# planar2r layout: the bases sit base_x(info) either side of the origin, so the two workspaces touch
# initial cameras (position, look-at), chosen so the robots fill the canvas between the two panels
CAMERA_MASS = ((0.35, -3.9, 1.25), (0.35, 0.0, -0.08))
CAMERA_FOV_DEG = 75.0  # vertical
HAND_SCALE = 0.45
HAND_ABOVE_CART = 0.4


def base_x(info: RigInfo) -> float:
    return arm_base_x(info.l1, info.l2)


def camera_arm(info: RigInfo) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Far enough that both workspaces fit the width of a canvas about 0.8 as wide as it is tall."""
    half_width = base_x(info) + info.l1 + info.l2 + 0.3
    dist = half_width / (math.tan(math.radians(CAMERA_FOV_DEG) / 2) * 0.8)
    return (0.0, -dist, 0.15 * dist), (0.0, 0.0, 0.0)


@dataclass
class Frame:
    """Everything one scene update needs (numbers only; built by the app from the RigView)."""

    status: str  # waiting | live | stopped
    q_m: Vec | None
    q_s: Vec | None
    ghost: Vec | None
    f_h: Vec | None
    f_e: Vec | None
    loss: float  # 0 … 1 over the last frame (teleop.dashboard.model.loss_level)
    now: float  # monotonic s, for the flash phase
    hand_active: bool = False


def spring_points(
    a: tuple[float, float, float], b: tuple[float, float, float], coils: int = 8, width: float = 0.07
) -> NDArray[np.float32]:
    """A zig-zag from a to b as (N, 2, 3) line segments (drawn in the x–z plane)."""
    pa, pb = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    d = pb - pa
    length = float(np.linalg.norm(d)) or 1e-9
    normal = np.array([-d[2], 0.0, d[0]]) / length
    n = 2 * coils
    s = np.linspace(0.0, 1.0, n + 3)
    offs = np.zeros(n + 3)
    offs[2:-2:2], offs[3:-2:2] = width, -width
    pts = pa[None, :] + s[:, None] * d[None, :] + offs[:, None] * normal[None, :]
    return np.stack([pts[:-1], pts[1:]], axis=1).astype(np.float32)


def _seg(*pts: tuple[float, float, float]) -> NDArray[np.float32]:
    p = np.asarray(pts, dtype=np.float32)
    return np.stack([p[:-1], p[1:]], axis=1)


class RigScene:
    """Builds the scene for one :class:`RigInfo` and updates it once per frame."""

    def __init__(self, server: Any, on_hand: Callable[[str, list[float], Any], bool | None]) -> None:
        self.server = server
        # (phase start|update|end, task target, the viser client that drags) from the gizmo;
        # False: refused (a locked page, dashboard/access.py), and the gizmo goes back to the master
        self.on_hand = on_hand
        self.info: RigInfo | None = None
        self.h: dict[str, Any] = {}
        self.root: Any = None
        self._banner: str | None = "waiting for rig …"
        self.hand_dragging = False
        self._colors: dict[str, tuple[int, int, int]] = {}
        self._last: dict[str, tuple[float, float, float]] = {}
        self._last_pts: dict[str, NDArray[np.float32]] = {}
        self._visible: dict[str, bool] = {}
        server.scene.set_up_direction("+z")
        # Plain lights, no shadows, no environment map: image-based lighting is most of the cost of a frame
        # in a software-rendered browser (headless Chromium here: ~0.6 fps with it, ~30 fps without).
        server.scene.configure_default_lights(True, cast_shadow=False)
        server.scene.configure_environment_map(None)
        server.scene.add_light_hemisphere(
            "/lights/sky", sky_color=(255, 255, 255), ground_color=(120, 120, 120), intensity=1.6
        )
        server.scene.add_light_directional("/lights/key", position=(1.5, -4.0, 3.0), intensity=1.6)
        self.waiting = server.scene.add_label(
            "/waiting", "waiting for rig …", position=(0.35, 0.0, 0.0), font_screen_scale=2.0, anchor="center-center"
        )

    # ------------------------------------------------------------------ build

    def build(self, info: RigInfo) -> None:
        sc = self.server.scene
        if self.root is not None:
            self.root.remove()  # and every child node with it
            self.h["hand"].remove()  # with its knob and label
        self.root = sc.add_frame("/rig", show_axes=False)
        self.h = {}
        self._colors = {}
        self._last = {}
        self._last_pts = {}
        self._visible = {}
        self._tint: dict[str, list[str]] = {}
        old, self.info = self.info, info
        h = self.h
        if info.model == "mass":
            self._camera(*CAMERA_MASS, moved=old is None or old.model != info.model)
            for name, z in (("master", Z_M), ("slave", Z_S)):
                h[f"{name}_rail"] = sc.add_box(
                    f"/rig/{name}_rail",
                    color=(120, 120, 120),
                    dimensions=(2 * RAIL_HALF, 0.08, 0.03),
                    position=(0.0, 0.0, z - CART[2] / 2 - 0.03),
                )
                h[f"{name}_label"] = sc.add_label(
                    f"/rig/{name}_label", name, position=(-RAIL_HALF, 0.0, z + 0.28), font_screen_scale=1.3
                )
            h["master"] = sc.add_box("/rig/master", color=MASTER_RGB, dimensions=CART, position=(0.0, 0.0, Z_M))
            h["slave"] = sc.add_box("/rig/slave", color=SLAVE_RGB, dimensions=CART, position=(0.0, 0.0, Z_S))
            h["ghost"] = sc.add_box(
                "/rig/ghost",
                color=GHOST_RGB,
                dimensions=CART,
                opacity=0.45,
                position=(0.0, 0.02, Z_M),
                cast_shadow=False,
            )
            h["ghost_label"] = sc.add_label(
                "/rig/ghost/label",
                "slave's view",
                position=(0.0, 0.0, -0.17),
                font_screen_scale=0.8,
                anchor="top-center",
            )
            self._environment_mass(info)
            hand_pos = (0.0, 0.0, Z_M + HAND_ABOVE_CART)
            axes = (True, False, False)
        else:
            reach = info.l1 + info.l2
            self._camera(*camera_arm(info), moved=old is None or old.model != info.model)
            bxs = base_x(info)
            # Each arm is a kinematic tree (base → link 1 → link 2), so a frame moves it with two
            # rotations; the ghost is a translucent third arm on the master's base.
            for name, bx, rgb, opacity, dy in (
                ("master", -bxs, MASTER_RGB, None, 0.0),
                ("slave", bxs, SLAVE_RGB, None, 0.0),
                ("ghost", -bxs, GHOST_RGB, 0.45, 0.06),
            ):
                root = f"/rig/{name}_arm"
                h[f"{name}_arm"] = sc.add_frame(root, show_axes=False, position=(bx, dy, 0.0))
                h[f"{name}_j1"] = sc.add_frame(f"{root}/j1", show_axes=False)
                h[f"{name}_j2"] = sc.add_frame(f"{root}/j1/j2", show_axes=False, position=(info.l1, 0.0, 0.0))
                w = 0.05 if name == "ghost" else 0.07
                h[f"{name}_link1"] = sc.add_box(
                    f"{root}/j1/link",
                    color=rgb,
                    dimensions=(info.l1, w, w),
                    position=(info.l1 / 2, 0.0, 0.0),
                    opacity=opacity,
                )
                h[f"{name}_link2"] = sc.add_box(
                    f"{root}/j1/j2/link",
                    color=rgb,
                    dimensions=(info.l2, w, w),
                    position=(info.l2 / 2, 0.0, 0.0),
                    opacity=opacity,
                )
                h[f"{name}_tip"] = sc.add_icosphere(
                    f"{root}/j1/j2/tip", radius=0.09, color=rgb, opacity=opacity, position=(info.l2, 0.0, 0.0)
                )
                if name != "ghost":
                    sc.add_icosphere(f"{root}/j1/j2/elbow", radius=0.07, color=(70, 70, 70))
                    sc.add_box(f"{root}/base", color=(80, 80, 80), dimensions=(0.3, 0.3, 0.12), position=(0, 0, -0.08))
                    sc.add_label(f"{root}/label", name, position=(-0.3, 0.0, -0.35), font_screen_scale=1.3)
            self._tint = {r: [f"{r}_link1", f"{r}_link2", f"{r}_tip"] for r in ("master", "slave")}
            h["ghost_label"] = sc.add_label(
                "/rig/ghost_arm/j1/j2/tip/label",
                "slave's view",
                position=(0.0, 0.0, -0.12),
                font_screen_scale=0.8,
                anchor="top-center",
            )
            self._environment_arm(info)
            hand_pos = (-bxs + reach, 0.0, 0.0)
            axes = (True, False, True)
        h["link"] = sc.add_line_segments("/rig/link", np.zeros((1, 2, 3), dtype=np.float32), LINK_OK, thickness=0.02)
        h["f_h"] = sc.add_line_segments(
            "/rig/f_h", np.zeros((1, 2, 3), dtype=np.float32), (200, 30, 160), thickness=0.03
        )
        h["f_e"] = sc.add_line_segments(
            "/rig/f_e", np.zeros((1, 2, 3), dtype=np.float32), (30, 160, 160), thickness=0.03
        )
        h["hand_spring"] = sc.add_line_segments(
            "/rig/hand_spring", np.zeros((1, 2, 3), dtype=np.float32), HAND_RGB, thickness=0.015, visible=False
        )
        hand = sc.add_transform_controls(
            "/hand",
            scale=HAND_SCALE,
            active_axes=axes,
            disable_rotations=True,
            disable_sliders=info.model == "mass",
            position=hand_pos,
            depth_test=False,
        )
        hand.on_update(self._hand_event)
        sc.add_icosphere("/hand/knob", radius=0.05, color=HAND_RGB, cast_shadow=False)
        sc.add_label(
            "/hand/label", "hand (drag)", position=(0.08, 0.0, 0.06), font_screen_scale=0.8, anchor="center-left"
        )
        h["hand"] = hand
        self.hand_dragging = False

    def _camera(self, position: tuple[float, float, float], look_at: tuple[float, float, float], moved: bool) -> None:
        """The initial camera for new pages; pages already open are moved only when the robot model changed
        (a new run of the same rig keeps the view a person chose)."""
        cam = self.server.initial_camera
        cam.position = position
        cam.look_at = look_at
        cam.up = (0.0, 0.0, 1.0)
        cam.fov = math.radians(CAMERA_FOV_DEG)
        if moved:
            for client in self.server.get_clients().values():
                client.camera.position = position
                client.camera.look_at = look_at

    def _environment_mass(self, info: RigInfo) -> None:
        sc, h = self.server.scene, self.h
        pos = info.env_position[0]
        if info.env_kind == "msd":
            x_wall = pos - 1.3
            h["env_wall"] = sc.add_box(
                "/rig/env_wall", color=ENV_RGB, dimensions=(0.06, 0.4, 0.5), position=(x_wall - 0.03, 0.0, Z_S + 0.05)
            )
            h["env_spring"] = sc.add_line_segments(
                "/rig/env_spring",
                spring_points((x_wall, 0, Z_S + 0.05), (pos, 0, Z_S + 0.05)),
                ENV_RGB,
                thickness=0.012,
            )
            h["env_damper"] = sc.add_line_segments(
                "/rig/env_damper", _seg((x_wall, 0, Z_S - 0.05), (pos, 0, Z_S - 0.05)), ENV_RGB, thickness=0.03
            )
            h["env_label"] = sc.add_label(
                "/rig/env_label",
                f"k={info.env_stiffness:g} c={info.env_damping:g}",
                position=(x_wall, 0.0, Z_S + 0.32),
                font_screen_scale=0.8,
            )
            self._x_wall = x_wall
        elif info.env_kind == "wall":
            h["env_wall"] = sc.add_box(
                "/rig/env_wall",
                color=ENV_RGB,
                dimensions=(0.06, 0.4, 0.5),
                position=(pos + CART[0] / 2 + 0.03, 0.0, Z_S + 0.05),
            )
            h["env_label"] = sc.add_label(
                "/rig/env_label", "wall", position=(pos + 0.1, 0.0, Z_S + 0.35), font_screen_scale=0.8
            )

    def _environment_arm(self, info: RigInfo) -> None:
        sc, h = self.server.scene, self.h
        px = base_x(info) + info.env_position[0]
        pz = info.env_position[1] if len(info.env_position) > 1 else 0.0
        if info.env_kind == "wall":
            h["env_wall"] = sc.add_box(
                "/rig/env_wall",
                color=ENV_RGB,
                dimensions=(0.05, 0.5, 4.0),
                position=(px + 0.025, 0.0, 0.0),
                opacity=0.7,
            )
        elif info.env_kind == "msd":
            h["env_anchor"] = sc.add_box(
                "/rig/env_anchor", color=ENV_RGB, dimensions=(0.12, 0.12, 0.12), position=(px, 0.0, pz)
            )
            h["env_spring"] = sc.add_line_segments(
                "/rig/env_spring", spring_points((px, 0, pz), (px + 1, 0, pz)), ENV_RGB, thickness=0.012
            )
        self._anchor = (px, pz)

    # ------------------------------------------------------------------ hand (viser thread pool)

    def _hand_target(self, position: Any) -> list[float]:
        x, z = float(position[0]), float(position[2])
        if self.info is None or self.info.model == "mass":
            return [x]
        return [x + base_x(self.info), z]

    def _hand_event(self, event: Any) -> None:
        phase = getattr(event, "phase", "update")
        if phase == "start":
            self.hand_dragging = True
        target = self._hand_target(event.target.position)
        if self.on_hand(phase, target, event.client) is False:
            self.hand_dragging = False
            return
        if phase == "end":
            self.hand_dragging = False

    # ------------------------------------------------------------------ per frame

    def _color(self, key: str, rgb: tuple[int, int, int]) -> None:
        """Set a handle's colour only when it changes (each assignment is a websocket message)."""
        if self._colors.get(key) != rgb:
            self._colors[key] = rgb
            handle = self.h[key]
            if hasattr(handle, "colors"):
                handle.colors = np.asarray(rgb, dtype=np.uint8)
            else:
                handle.color = rgb

    def _pos(self, key: str, xyz: tuple[float, float, float]) -> None:
        """Move a node only if it moved by more than 0.1 mm (each assignment is a websocket message)."""
        old = self._last.get(key)
        if old is None or max(abs(a - b) for a, b in zip(old, xyz, strict=True)) > 1e-4:
            self._last[key] = xyz
            self.h[key].position = xyz

    def _rot(self, key: str, angle: float) -> None:
        """A joint: rotation by ``angle`` in the x–z plane (about −y, so +angle turns x towards z)."""
        old = self._last.get(key)
        if old is None or abs(old[0] - angle) > 1e-4:
            self._last[key] = (angle, 0.0, 0.0)
            self.h[key].wxyz = (math.cos(angle / 2), 0.0, -math.sin(angle / 2), 0.0)

    def _vis(self, key: str, visible: bool) -> None:
        if self._visible.get(key) != visible:
            self._visible[key] = visible
            self.h[key].visible = visible

    def _points(self, key: str, pts: NDArray[np.float32]) -> None:
        old = self._last_pts.get(key)
        if old is None or old.shape != pts.shape or float(np.max(np.abs(old - pts))) > 1e-4:
            self._last_pts[key] = pts
            self.h[key].points = pts

    def update(self, f: Frame) -> None:
        banner = {"waiting": "waiting for rig …", "stopped": "rig stopped (waiting for it to come back)"}.get(f.status)
        if banner != self._banner:
            self._banner = banner
            if banner is not None:
                self.waiting.text = banner
            self.waiting.visible = banner is not None
        if self.info is None:
            return
        info = self.info
        stopped = f.status != "live"
        link_rgb = LINK_OK
        if stopped:
            link_rgb = STOPPED_RGB
        elif f.loss > 0.05:
            link_rgb = LINK_LOST if int(f.now * 8.0) % 2 == 0 else LINK_LOST_DIM
        self._color("link", link_rgb)
        for role, rgb in (("master", MASTER_RGB), ("slave", SLAVE_RGB)):
            for key in self._tint.get(role, [role]):
                self._color(key, STOPPED_RGB if stopped else rgb)
        if f.q_m is None or f.q_s is None:
            return
        if info.model == "mass":
            self._update_mass(f)
        else:
            self._update_arm(f)

    def _update_mass(self, f: Frame) -> None:
        h = self.h
        assert f.q_m is not None and f.q_s is not None
        xm, xs = float(f.q_m[0]), float(f.q_s[0])
        self._pos("master", (xm, 0.0, Z_M))
        self._pos("slave", (xs, 0.0, Z_S))
        self._vis("ghost", f.ghost is not None)
        if f.ghost is not None:
            self._pos("ghost", (float(f.ghost[0]), 0.02, Z_M))
        self._points("link", _seg((xm, 0.0, Z_M - CART[2] / 2), (xs, 0.0, Z_S + CART[2] / 2)))
        if "env_spring" in h:
            xw, xc = self._x_wall, xs - CART[0] / 2
            self._points("env_spring", spring_points((xw, 0, Z_S + 0.05), (xc, 0, Z_S + 0.05)))
            self._points("env_damper", _seg((xw, 0, Z_S - 0.05), (xw + 0.6 * (xc - xw), 0, Z_S - 0.05)))
        self._forces(f, (xm, Z_M + 0.05), (xs, Z_S + 0.05))
        self._hand_follow((xm, 0.0, Z_M + HAND_ABOVE_CART), (xm, 0.0, Z_M + CART[2] / 2))

    def _update_arm(self, f: Frame) -> None:
        h = self.h
        info = self.info
        assert info is not None and f.q_m is not None and f.q_s is not None
        tips = {}
        bxs = base_x(info)
        arms = [("master", f.q_m, -bxs), ("slave", f.q_s, bxs)]
        self._vis("ghost_arm", f.ghost is not None)
        if f.ghost is not None:
            arms.append(("ghost", f.ghost, -bxs))
        for name, q, bx in arms:
            self._rot(f"{name}_j1", float(q[0]))
            self._rot(f"{name}_j2", float(q[1]))
            if name != "ghost":
                _elbow, (tx, tz) = info.elbow_and_tip(q)
                tips[name] = (bx + tx, tz)
        (mx, mz), (sx, sz) = tips["master"], tips["slave"]
        self._points("link", _seg((mx, 0.0, mz), (sx, 0.0, sz)))
        if "env_spring" in h:
            px, pz = self._anchor
            self._points("env_spring", spring_points((px, 0, pz), (sx, 0, sz), coils=6, width=0.05))
        self._forces(f, (mx, mz), (sx, sz))
        self._hand_follow((mx, 0.0, mz), (mx, 0.0, mz))

    def _forces(self, f: Frame, at_m: tuple[float, float], at_s: tuple[float, float]) -> None:
        """F_h on the master and −F_e (what the slave feels) as lines, 0.3 m per N."""
        for key, force, (x, z), sign in (("f_h", f.f_h, at_m, 1.0), ("f_e", f.f_e, at_s, -1.0)):
            fx = sign * float(force[0]) if force is not None and len(force) else 0.0
            fz = sign * float(force[1]) if force is not None and len(force) > 1 else 0.0
            mag = math.hypot(fx, fz)
            self._vis(key, mag > 1e-3)
            if mag > 1e-3:
                self._points(key, _seg((x, -0.15, z), (x + 0.3 * fx, -0.15, z + 0.3 * fz)))

    def _hand_follow(self, rest: tuple[float, float, float], attach: tuple[float, float, float]) -> None:
        """Park the gizmo on the master while nobody drags it; draw the hand spring while they do."""
        if self.hand_dragging:
            p = self.h["hand"].position
            self._points("hand_spring", _seg((float(p[0]), 0.0, float(p[2])), attach))
            self._vis("hand_spring", True)
        else:
            self._vis("hand_spring", False)
            self._pos("hand", rest)
