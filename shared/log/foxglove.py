"""Foxglove-native messages derived from the rig's own: the robots and the environment as
``foxglove.SceneUpdate`` with ``foxglove.FrameTransforms``, events as ``foxglove.Log``, and the
tracking error for a plot (docs/foxglove.md). Pure: dicts in, dicts out (JSON after
:func:`teleop.shared.core.messages.encode`), no clock and no I/O; the simulator's log
(:mod:`teleop.shared.log.simlog`) and
the live recorder (:mod:`teleop.recorder.node`) both call it.

Geometry mirrors the dashboard (dashboard/scene.py): world frame z up, the robots move in the x–z
plane (task x → world x, task y → world z). ``mass``: two carts on rails, master at z = ``Z_M`` above
the slave at z = ``Z_S``; the slave's rail carries the environment (a spring and damper to a fixed
wall for ``msd``, a wall face for ``wall``). ``planar2r``: two arms with bases ``base_x`` either side
of the origin, each a frame tree ``<arm>_base`` → ``<arm>_link1`` (rotation q₁) → ``<arm>_link2``
(at l₁, rotation q₂). The ghost — where the slave thinks the master is (:class:`SlaveView`) — is a
translucent third body on the master's side. The master–slave line is green while the channel
passes (L ≥ 0.5) and red while it does not.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import msgspec

from teleop.shared.core.config import Scenario
from teleop.shared.core.messages import TRACKING_TOPIC, Tracking
from teleop.shared.core.numbers import finite_float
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
    "LOG_TOPIC",
    "SCENE_HZ",
    "SCENE_TOPIC",
    "TF_TOPIC",
    "TRACKING_TOPIC",
    "LiveDeriver",
    "SceneGeometry",
    "SlaveView",
    "frame_transforms",
    "log_level",
    "log_message",
    "scene_update",
    "timestamp",
    "tracking",
]

SCENE_TOPIC = "/foxglove/scene"
TF_TOPIC = "/foxglove/tf"
LOG_TOPIC = "/foxglove/log"
SCENE_HZ = 40.0  # scene, transforms and tracking error per second of rig time (not one per 1 kHz tick)

# foxglove.LogLevel
INFO, WARNING, ERROR = 2, 3, 4

RAIL_RGB = (120, 120, 120)
GHOST_ALPHA = 0.45

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class SceneGeometry:
    """What the scene needs of a scenario: the robot model, link lengths (m), the environment, and
    what the ghost integrates (b, λ, the slave's ``on_missing``)."""

    model: str = "mass"
    l1: float = 1.0
    l2: float = 1.0
    env_kind: str = "free"
    env_position: tuple[float, ...] = (0.0,)
    b: float = 1.2
    lam: float = 1.0
    rate_hz: float = 1000.0
    on_missing: str = "zero"

    @staticmethod
    def from_scenario(s: Scenario) -> SceneGeometry:
        r = s.master.robot
        return SceneGeometry(
            model=r.model,
            l1=r.l1,
            l2=r.l2,
            env_kind=s.environment.kind,
            env_position=tuple(s.environment.position),
            b=s.control.b,
            lam=s.control.lam,
            rate_hz=s.run.rate_hz,
            on_missing=s.channel.on_missing,
        )

    @staticmethod
    def guess(n_joints: int, rate_hz: float = 1000.0) -> SceneGeometry:
        """A rig whose scenario is unknown (the live recorder): 1 joint is ``mass``, 2 is ``planar2r``
        with 1 m links; no environment drawn; b and λ the paper's."""
        return SceneGeometry(model="planar2r" if n_joints == 2 else "mass", rate_hz=rate_hz)

    @property
    def base_x(self) -> float:
        """planar2r: distance of each arm's base from the origin."""
        return arm_base_x(self.l1, self.l2)


class SlaveView:
    """The ghost: q* with q̇* = r* − λ q*, r* = √(2/b) u_s (DESIGN §1 with K_s = b), integrated over
    the ``channel/to_slave`` packets in the order the relay delivered them, each taken at its own
    ``t``. A gap between packets is filled as the slave's ``on_missing`` fills it: ``zero`` uses
    r* = 0 after one tick, ``hold`` keeps the last r*. Starts at the master's first position."""

    def __init__(self, geo: SceneGeometry) -> None:
        self.lam = geo.lam
        self.dt_s = 1.0 / geo.rate_hz
        self.hold = geo.on_missing == "hold"
        self.scale = math.sqrt(2.0 / geo.b)
        self.q: list[float] | None = None
        self._r: list[float] = []
        self.t: float | None = None
        self._exp_dt, self._exp = math.nan, math.nan  # the last dt advanced by, and its e^{−λ dt}

    def start(self, q_m: Sequence[float]) -> None:
        """Start from the master's position, if not started yet."""
        if self.q is None:
            self.q = [float(x) for x in q_m]
            self._r = [0.0] * len(self.q)

    def _advance(self, dt: float) -> None:
        assert self.q is not None
        if dt <= 0.0:
            return
        if self.lam > 0.0:  # exact for r* constant over dt: q ← r/λ + (q − r/λ) e^{−λ dt}
            if dt != self._exp_dt:  # one packet a tick: dt is nearly always the last one
                self._exp_dt, self._exp = dt, math.exp(-self.lam * dt)
            e, lam = self._exp, self.lam
            if len(self.q) == 1:  # the same operations, without a comprehension's cost (one packet a tick)
                r0 = self._r[0]
                self.q = [r0 / lam + (self.q[0] - r0 / lam) * e]
            else:
                self.q = [r / lam + (q - r / lam) * e for q, r in zip(self.q, self._r, strict=True)]
        else:
            self.q = [q + r * dt for q, r in zip(self.q, self._r, strict=True)]

    def feed(self, t: float, u_s: Sequence[float]) -> None:
        """One delivered packet made at rig time ``t`` carrying u_s (ignored before :meth:`start`,
        or if its length is not the joint count)."""
        if self.q is None or len(u_s) != len(self.q) or not math.isfinite(t):
            return
        last_t = self.t
        if last_t is not None and t > last_t:
            gap, dt = t - last_t, self.dt_s
            first = dt if dt < gap else gap  # min(gap, dt_s)
            self._advance(first)
            if gap > first + 1e-9:
                if not self.hold:
                    self._r = [0.0] * len(self._r)
                self._advance(gap - first)
        if self.t is None or t > self.t:
            self.t = t
        if len(u_s) == 1:
            self._r = [self.scale * float(u_s[0])]
        else:
            self._r = [self.scale * float(u) for u in u_s]


def timestamp(ns: int) -> dict[str, int]:
    """A foxglove ``time`` from nanoseconds since the Unix epoch."""
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _pose(p: Vec3 = (0.0, 0.0, 0.0), angle: float = 0.0) -> dict[str, Any]:
    """Position and a rotation by ``angle`` in the x–z plane (about −y: +angle turns x towards z)."""
    return {
        "position": {"x": p[0], "y": p[1], "z": p[2]},
        "orientation": {"x": 0.0, "y": -math.sin(angle / 2), "z": 0.0, "w": math.cos(angle / 2)},
    }


def _color(rgb: tuple[int, int, int], a: float = 1.0) -> dict[str, float]:
    return {"r": rgb[0] / 255, "g": rgb[1] / 255, "b": rgb[2] / 255, "a": a}


def _cube(p: Vec3, size: Vec3, rgb: tuple[int, int, int], a: float = 1.0) -> dict[str, Any]:
    return {"pose": _pose(p), "size": {"x": size[0], "y": size[1], "z": size[2]}, "color": _color(rgb, a)}


def _sphere(p: Vec3, d: float, rgb: tuple[int, int, int], a: float = 1.0) -> dict[str, Any]:
    return {"pose": _pose(p), "size": {"x": d, "y": d, "z": d}, "color": _color(rgb, a)}


def _line(points: Sequence[Vec3], rgb: tuple[int, int, int], thickness: float) -> dict[str, Any]:
    """A line strip through ``points``, ``thickness`` in m."""
    return {
        "type": 0,
        "pose": _pose(),
        "thickness": thickness,
        "scale_invariant": False,
        "points": [{"x": p[0], "y": p[1], "z": p[2]} for p in points],
        "color": _color(rgb),
        "colors": [],
        "indices": [],
    }


def _text(p: Vec3, text: str, size: float = 0.12) -> dict[str, Any]:
    return {
        "pose": _pose(p),
        "billboard": True,
        "font_size": size,
        "scale_invariant": False,
        "color": _color((30, 30, 30)),
        "text": text,
    }


def _spring(a: Vec3, b: Vec3, coils: int = 8, width: float = 0.07) -> list[Vec3]:
    """A zig-zag from a to b in the x–z plane (dashboard/scene.py ``spring_points``)."""
    dx, dz = b[0] - a[0], b[2] - a[2]
    length = math.hypot(dx, dz) or 1e-9
    nx, nz = -dz / length, dx / length
    n = 2 * coils
    pts = []
    for i in range(n + 3):
        s = i / (n + 2)
        off = 0.0 if i < 2 or i > n else (width if i % 2 == 0 else -width)
        pts.append((a[0] + s * dx + off * nx, a[1], a[2] + s * dz + off * nz))
    return pts


def _entity(ns: int, frame: str, ident: str, **prims: list[dict[str, Any]]) -> dict[str, Any]:
    ent: dict[str, Any] = {
        "timestamp": timestamp(ns),
        "frame_id": frame,
        "id": ident,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": True,
        "metadata": [],
    }
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"):
        ent[kind] = prims.get(kind, [])
    return ent


def _tf(ns: int, parent: str, child: str, p: Vec3, angle: float = 0.0) -> dict[str, Any]:
    pose = _pose(p, angle)
    return {
        "timestamp": timestamp(ns),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": pose["position"],
        "rotation": pose["orientation"],
    }


def _tips(geo: SceneGeometry, q: Sequence[float], bx: float) -> tuple[float, float]:
    """planar2r end effector in world (x, z) for an arm with its base at x = bx (DESIGN §4)."""
    return (
        bx + geo.l1 * math.cos(q[0]) + geo.l2 * math.cos(q[0] + q[1]),
        geo.l1 * math.sin(q[0]) + geo.l2 * math.sin(q[0] + q[1]),
    )


def frame_transforms(
    geo: SceneGeometry, q_m: Sequence[float], q_s: Sequence[float], ghost: Sequence[float] | None, ns: int
) -> dict[str, Any]:
    """``foxglove.FrameTransforms``: where each body's frame is in ``world`` at time ``ns``. ``mass``:
    frames ``master``, ``slave``, ``ghost`` at the carts' centres; ``planar2r``: ``<arm>_base``,
    ``<arm>_link1``, ``<arm>_link2`` for arm in master, slave, ghost (the ghost at the master's
    last position until it has one)."""
    g = q_m if ghost is None else ghost
    out = []
    if geo.model == "mass":
        out.append(_tf(ns, "world", "master", (float(q_m[0]), 0.0, Z_M)))
        out.append(_tf(ns, "world", "slave", (float(q_s[0]), 0.0, Z_S)))
        out.append(_tf(ns, "world", "ghost", (float(g[0]), 0.02, Z_M)))
    else:
        bx = geo.base_x
        for arm, q, x, y in (("master", q_m, -bx, 0.0), ("slave", q_s, bx, 0.0), ("ghost", g, -bx, 0.06)):
            out.append(_tf(ns, "world", f"{arm}_base", (x, y, 0.0)))
            out.append(_tf(ns, f"{arm}_base", f"{arm}_link1", (0.0, 0.0, 0.0), float(q[0])))
            out.append(_tf(ns, f"{arm}_link1", f"{arm}_link2", (geo.l1, 0.0, 0.0), float(q[1])))
    return {"transforms": out}


def scene_update(geo: SceneGeometry, q_m: Sequence[float], q_s: Sequence[float], L: float, ns: int) -> dict[str, Any]:
    """``foxglove.SceneUpdate`` at time ``ns``: the bodies (in the frames of :func:`frame_transforms`),
    the rails or bases, the environment and the master–slave line (in ``world``; green while L ≥ 0.5,
    red otherwise)."""
    ents = []
    link_rgb = LINK_OK if L >= 0.5 else LINK_LOST
    if geo.model == "mass":
        xm, xs = float(q_m[0]), float(q_s[0])
        for arm, rgb, a in (("master", MASTER_RGB, 1.0), ("slave", SLAVE_RGB, 1.0), ("ghost", GHOST_RGB, GHOST_ALPHA)):
            label = "slave's view" if arm == "ghost" else arm
            ents.append(
                _entity(
                    ns, arm, arm, cubes=[_cube((0.0, 0.0, 0.0), CART, rgb, a)], texts=[_text((0.0, 0.0, 0.2), label)]
                )
            )
        rails = [_cube((0.0, 0.0, z - CART[2] / 2 - 0.03), (2 * RAIL_HALF, 0.08, 0.03), RAIL_RGB) for z in (Z_M, Z_S)]
        env = _mass_environment(geo, xs)
        ents.append(_entity(ns, "world", "rails", cubes=rails + env.pop("cubes", [])))
        ents.append(_entity(ns, "world", "environment", **env))
        link = [(xm, 0.0, Z_M - CART[2] / 2), (xs, 0.0, Z_S + CART[2] / 2)]
    else:
        for arm, rgb, a in (("master", MASTER_RGB, 1.0), ("slave", SLAVE_RGB, 1.0), ("ghost", GHOST_RGB, GHOST_ALPHA)):
            w = 0.05 if arm == "ghost" else 0.07
            ents.append(
                _entity(ns, f"{arm}_link1", f"{arm}_link1", cubes=[_cube((geo.l1 / 2, 0, 0), (geo.l1, w, w), rgb, a)])
            )
            ents.append(
                _entity(
                    ns,
                    f"{arm}_link2",
                    f"{arm}_link2",
                    cubes=[_cube((geo.l2 / 2, 0, 0), (geo.l2, w, w), rgb, a)],
                    spheres=[_sphere((geo.l2, 0, 0), 0.18, rgb, a)],
                    texts=[_text((geo.l2, 0, 0.2), "slave's view")] if arm == "ghost" else [],
                )
            )
            if arm != "ghost":
                ents.append(
                    _entity(
                        ns,
                        f"{arm}_base",
                        f"{arm}_base",
                        cubes=[_cube((0, 0, -0.08), (0.3, 0.3, 0.12), (80, 80, 80))],
                        texts=[_text((-0.3, 0, -0.35), arm)],
                    )
                )
        mx, mz = _tips(geo, q_m, -geo.base_x)
        sx, sz = _tips(geo, q_s, geo.base_x)
        ents.append(_entity(ns, "world", "environment", **_arm_environment(geo, (sx, sz))))
        link = [(mx, 0.0, mz), (sx, 0.0, sz)]
    ents.append(_entity(ns, "world", "link", lines=[_line(link, link_rgb, 0.02)]))
    return {"deletions": [], "entities": ents}


def _mass_environment(geo: SceneGeometry, xs: float) -> dict[str, list[dict[str, Any]]]:
    pos = geo.env_position[0] if geo.env_position else 0.0
    if geo.env_kind == "msd":
        x_wall, xc = pos - 1.3, xs - CART[0] / 2
        return {
            "cubes": [_cube((x_wall - 0.03, 0.0, Z_S + 0.05), (0.06, 0.4, 0.5), ENV_RGB)],
            "lines": [
                _line(_spring((x_wall, 0.0, Z_S + 0.05), (xc, 0.0, Z_S + 0.05)), ENV_RGB, 0.012),
                _line([(x_wall, 0.0, Z_S - 0.05), (x_wall + 0.6 * (xc - x_wall), 0.0, Z_S - 0.05)], ENV_RGB, 0.03),
            ],
        }
    if geo.env_kind == "wall":
        return {"cubes": [_cube((pos + CART[0] / 2 + 0.03, 0.0, Z_S + 0.05), (0.06, 0.4, 0.5), ENV_RGB)]}
    return {}


def _arm_environment(geo: SceneGeometry, tip: tuple[float, float]) -> dict[str, list[dict[str, Any]]]:
    px = geo.base_x + (geo.env_position[0] if geo.env_position else 0.0)
    pz = geo.env_position[1] if len(geo.env_position) > 1 else 0.0
    if geo.env_kind == "wall":
        return {"cubes": [_cube((px + 0.025, 0.0, 0.0), (0.05, 0.5, 4.0), ENV_RGB, 0.7)]}
    if geo.env_kind == "msd":
        return {
            "cubes": [_cube((px, 0.0, pz), (0.12, 0.12, 0.12), ENV_RGB)],
            "lines": [_line(_spring((px, 0.0, pz), (tip[0], 0.0, tip[1]), coils=6, width=0.05), ENV_RGB, 0.012)],
        }
    return {}


def tracking(t: float, q_m: Sequence[float], q_s: Sequence[float]) -> dict[str, Any]:
    """The tracking error e = q_m − q_s per joint at rig time ``t``
    (:class:`teleop.shared.core.messages.Tracking`, as a dict)."""
    out: dict[str, Any] = msgspec.to_builtins(Tracking(t, [float(a) - float(b) for a, b in zip(q_m, q_s, strict=True)]))
    return out


_ERROR_WORDS = ("diverged", "lost", "failed")
_WARNING_WORDS = ("gone", "late", "skipped", "rejected", "bad", "no link", "epoch changed")


def log_level(event: str) -> int:
    """foxglove.LogLevel of an event (docs/contract.md, ``events``): ERROR for a divergence, lost
    messages or a failed write; WARNING for a peer gone, late or bad packets, skipped ticks, rejected
    commands, no link, an epoch change; INFO otherwise (started, stopped, peer ok, settings changed, …)."""
    e = event.lower()
    if any(w in e for w in _ERROR_WORDS):
        return ERROR
    if any(w in e for w in _WARNING_WORDS):
        return WARNING
    return INFO


def log_message(ev: dict[str, Any], ns: int) -> dict[str, Any]:
    """``foxglove.Log`` of one ``events`` payload (``{"t", "source", "event", "detail"}``) at time
    ``ns``: the event and its detail as the message, the source as the name."""
    event = str(ev.get("event", ""))
    detail = ev.get("detail")
    text = event if detail is None else f"{event}: {json.dumps(detail, ensure_ascii=False)}"
    return {
        "timestamp": timestamp(ns),
        "level": log_level(event),
        "message": text,
        "name": str(ev.get("source", "")),
        "file": "",
        "line": 0,
    }


def _numbers(x: Any, n: int | None = None) -> list[float] | None:
    """``x`` as a list of finite floats (of length ``n`` if given), or None."""
    if type(x) is list and len(x) == 1 and n in (None, 1):  # one joint: the usual case, as below
        v = x[0]
        if type(v) is float and -math.inf < v < math.inf:
            return [v]
    if not isinstance(x, list) or not x or (n is not None and len(x) != n):
        return None
    out = []
    for v in x:
        if type(v) is float and -math.inf < v < math.inf:  # the usual case, as _number takes it
            out.append(v)
            continue
        f = finite_float(v)
        if f is None:
            return None
        out.append(f)
    return out


def _time(x: Any) -> float | None:
    """A rig time: finite and within 30 years of the epoch (a larger one is a forgery or a bug)."""
    if type(x) is float:  # the usual case: finite and in range is all _number would add
        return x if -1e9 < x < 1e9 else None
    t = finite_float(x)
    return t if t is not None and abs(t) < 1e9 else None


_PENDING_MAX = 4096  # packets and states a LiveDeriver holds before it applies them


class LiveDeriver:
    """The Foxglove topics of a live rig, from the messages a recorder takes (in its order): a
    scene, its transforms and the tracking error each time the master's rig time ``t`` crosses a
    multiple of 1/``scene_hz``, once both sites' states are known; a log line per event. The
    geometry is ``geo``, or guessed from the epoch's joint count (:meth:`SceneGeometry.guess`) until
    then nothing is drawn. Payloads that do not fit (wrong types, lengths, non-finite numbers) are
    skipped. Pure: :meth:`take` returns (topic, message) pairs for the caller to write."""

    def __init__(self, geo: SceneGeometry | None = None, scene_hz: float = SCENE_HZ) -> None:
        self.geo = geo
        self.scene_hz = scene_hz
        self.view: SlaveView | None = SlaveView(geo) if geo is not None else None
        self.q_s: list[float] | None = None
        self.L = 1.0
        self._next_frame = -math.inf
        # Taken and not yet applied (a frame needs them, 40 times a second; applied in order then, as
        # if at once: nothing in between reads them): ``channel/to_slave`` (t, wave) for the ghost,
        # the ``slave/state`` q candidates for q_s.
        self._to_slave: list[tuple[Any, Any]] = []
        self._slave_q: list[Any] = []

    def _apply_pending(self) -> None:
        """Feed the ghost the packets taken since, and make q_s the newest valid slave q taken since."""
        if self._to_slave:
            view, n = self.view, self._n()
            assert view is not None
            for t, wave in self._to_slave:
                tt, u = _time(t), _numbers(wave, n)
                if tt is not None and u is not None:
                    view.feed(tt, u)
            self._to_slave.clear()
        if self._slave_q:
            n = self._n()
            for q in reversed(self._slave_q):
                got = _numbers(q, n)
                if got is not None:
                    self.q_s = got
                    break
            self._slave_q.clear()

    def set_geometry(self, geo: SceneGeometry) -> None:
        """Draw with ``geo`` from now on (the rig's scenario, once known; the ghost starts again)."""
        if geo != self.geo:
            if self.view is not None:
                self._apply_pending()
            self.geo = geo
            self.view = SlaveView(geo)

    def _n(self) -> int | None:
        return None if self.geo is None else (2 if self.geo.model == "planar2r" else 1)

    def frame_due(self, t: Any) -> bool:
        """Whether a ``master/state`` message with rig time ``t`` can matter to :meth:`take`, whatever
        else it holds: False when take would return nothing and change nothing (nothing drawn yet, a
        bad ``t``, or the ghost started and the next frame not due), so a caller may skip decoding it."""
        if self.geo is None or self.view is None:
            return False
        tt = _time(t)
        if tt is None:
            return False
        if tt + 1.0 < self._next_frame or self.view.q is None:  # a new run, or the ghost to start
            return True
        if self.q_s is None and self._slave_q:
            self._apply_pending()
        return self.q_s is not None and self.scene_hz > 0 and tt >= self._next_frame

    def take_slave_q(self, q: Any) -> None:
        """:meth:`take` of a ``slave/state`` message whose ``q`` is this (it adds no message)."""
        if self.view is not None and self.geo is not None:
            self._slave_q.append(q)
            if len(self._slave_q) >= _PENDING_MAX:
                self._apply_pending()

    def take_to_slave(self, t: Any, wave: Any) -> None:
        """:meth:`take` of a ``channel/to_slave`` packet with this ``t`` and ``wave`` (it adds no message)."""
        if self.view is not None and self.geo is not None:
            self._to_slave.append((t, wave))
            if len(self._to_slave) >= _PENDING_MAX:
                self._apply_pending()

    def take(self, short: str, msg: dict[str, Any], ns: int) -> list[tuple[str, dict[str, Any]]]:
        """What one message of topic ``short`` (``master/state``, ``events``, …) logged at ``ns``
        adds to the Foxglove topics."""
        if short == "events":
            if isinstance(msg.get("event"), str) and isinstance(msg.get("source"), str):
                return [(LOG_TOPIC, log_message(msg, ns))]
            return []
        if short == "epoch":
            n, rate = msg.get("n_joints"), finite_float(msg.get("rate_hz"))
            if self.geo is None and n in (1, 2) and not isinstance(n, bool) and rate is not None and rate > 0:
                self.geo = SceneGeometry.guess(n, rate)
                self.view = SlaveView(self.geo)
            return []
        if self.geo is None or self.view is None:
            return []
        if short == "slave/state":
            self.take_slave_q(msg.get("q"))
        elif short == "channel/stats":
            L = finite_float(msg.get("L"))
            if L is not None:
                self.L = L
        elif short == "channel/to_slave":
            self.take_to_slave(msg.get("t"), msg.get("wave"))
        elif short == "master/state":
            self._apply_pending()
            t, q = _time(msg.get("t")), _numbers(msg.get("q"), self._n())
            if t is None or q is None:
                return []
            if t + 1.0 < self._next_frame:  # rig time went back: a new run (the epoch changed)
                self._next_frame = -math.inf
                self.view = SlaveView(self.geo)
            self.view.start(q)
            if self.q_s is None or self.scene_hz <= 0 or t < self._next_frame:
                return []
            self._next_frame = (math.floor(t * self.scene_hz + 1e-9) + 1) / self.scene_hz
            return [
                (TF_TOPIC, frame_transforms(self.geo, q, self.q_s, self.view.q, ns)),
                (SCENE_TOPIC, scene_update(self.geo, q, self.q_s, self.L, ns)),
                (TRACKING_TOPIC, tracking(t, q, self.q_s)),
            ]
        return []
