"""The live site's roles: one loop (shared/runtime/live_site.py) that asks no role question, over a
role object (master_site/site.py, slave_site/site.py) that answers what the loop needs. Pure: no
processes (the rig that runs these objects is in tests/test_live_rig.py and the other test_live_*)."""

from __future__ import annotations

import ast
import inspect
from pathlib import Path

import numpy as np
import pytest

from teleop.master_site.site import MasterSite
from teleop.scenarios import path as scenario_path
from teleop.shared.core.config import Scenario, load_scenario
from teleop.shared.core.messages import WavePacket, encode
from teleop.shared.core.sim import simulate
from teleop.shared.runtime import live_site
from teleop.shared.runtime.live_site import Receiver, Site
from teleop.slave_site.site import SlaveSite

REPO = Path(__file__).resolve().parent.parent
ROLE_WORDS = {"master", "slave"}
ABOVE_RUNTIME = ("teleop.master_site", "teleop.slave_site", "teleop.shared.log")  # and its sibling, the log

# Gains that differ (k_m ≠ k_s ≠ b), an msd environment with mass (the slave's added mass), no loss:
# what the two sites are given differently must show in the trajectories.
UNEQUAL = [
    "run.duration_s=3.0",
    "channel.loss.model='none'",
    "control.k_m=2.0",
    "control.k_s=0.7",
    "environment.mass=0.3",
]
ARMS = [
    *UNEQUAL,
    "robot.model='planar2r'",
    "robot.gravity=9.81",
    "master.q0=[0.3, 0.5]",
    "slave.q0=[-0.2, 1.0]",
    "environment.position=[1.0, 0.5]",
    "operator.amplitude=[1.0, -0.5]",
]


def _scenario(*sets: str) -> Scenario:
    return load_scenario(scenario_path("paper_loss2"), list(sets))


def _sites(s: Scenario) -> tuple[MasterSite, SlaveSite]:
    return MasterSite(s, "paper_loss2", [], 0.0), SlaveSite(s)


def test_the_loop_asks_no_role_question() -> None:
    """No ``is_master``, no comparison with a role's name or with ``role`` in the loop's module, and no
    import of a role's package or of the log layer (what only the master needs)."""
    tree = ast.parse((REPO / "shared/runtime/live_site.py").read_text())
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Name | ast.Attribute):
            name = node.id if isinstance(node, ast.Name) else node.attr
            if name == "is_master":
                found.append(f"l.{node.lineno}: is_master")
        if isinstance(node, ast.Compare):
            for side in [node.left, *node.comparators]:
                if isinstance(side, ast.Constant) and side.value in ROLE_WORDS:
                    found.append(f"l.{node.lineno}: compares with {side.value!r}")
                if (isinstance(side, ast.Name) and side.id == "role") or (
                    isinstance(side, ast.Attribute) and side.attr == "role"
                ):
                    found.append(f"l.{node.lineno}: compares the role")
        if isinstance(node, ast.ImportFrom) and node.module is not None and node.module.startswith(ABOVE_RUNTIME):
            found.append(f"l.{node.lineno}: imports {node.module}")
    assert not found, found


def _protocol_methods() -> list[str]:
    return [n for n, v in vars(Site).items() if not n.startswith("_") and inspect.isfunction(v)]


def test_each_site_answers_the_protocol() -> None:
    """Both role objects are :class:`Site`s: every attribute, and every method with the protocol's
    parameters; each receives on its own key and takes its own operator commands."""
    master, slave = _sites(_scenario())
    methods = _protocol_methods()
    assert {"join", "force", "reported_force", "apply", "follow_epoch", "summary"} <= set(methods)
    for site in (master, slave):
        assert isinstance(site, Site)
        for name in methods:
            want = list(inspect.signature(getattr(Site, name)).parameters)[1:]  # without self
            assert list(inspect.signature(getattr(site, name)).parameters) == want, (site.role, name)
    assert (master.role, master.rx_key) == ("master", "channel/to_master")
    assert (slave.role, slave.rx_key) == ("slave", "channel/to_slave")
    assert master.command_kinds == {"pulse", "handle", "reset"} and slave.command_kinds == {"reset"}
    assert master.model.master_side and not slave.model.master_side
    assert master.scenario is slave.scenario


@pytest.mark.parametrize("sets", [UNEQUAL, ARMS], ids=["mass", "planar2r"])
def test_the_two_roles_step_as_the_simulator_does(sets: list[str]) -> None:
    """The master's and the slave's objects, stepped in lockstep as the simulator couples them (no loss,
    each packet used one tick after it was made) through their live path (a :class:`Receiver` fed the
    peer's encoded wave packet, ``Receiver.take``, then ``SiteModel.step``, as ``SiteLoop.run`` ticks),
    give the simulator's trajectories bit for bit: q, τ, the waves, x, the stored energy and the force
    each state reports (F_h, F_e with the added mass)."""
    s = _scenario(*sets)
    res = simulate(s)
    master, slave = _sites(s)
    ticks = res.t.shape[0]
    n = master.model.n
    dt = s.run.dt_s
    hold = s.channel.on_missing == "hold"
    rx = {tag: Receiver(n, dt, s.live.grace_ticks, hold, s.live.watchdog_ms, 10) for tag in "ms"}
    got: dict[str, list[np.ndarray]] = {k: [] for k in ("q_m", "q_s", "tau_m", "tau_s", "u_m", "v_s")}
    got |= {k: [] for k in ("f_h", "f_e", "x_m", "x_s", "stored_m", "stored_s")}
    sent: dict[str, bytes] = {}  # nothing received at tick 0: the peer is not there yet, the wave is zero
    for k in range(ticks):
        t, now_ns = k * dt, k * 1_000_000
        out = {}
        for site, tag, peer in ((master, "m", "s"), (slave, "s", "m")):
            if peer in sent:
                assert rx[tag].offer(sent[peer], k, now_ns)
            f_task = site.force(k, t)
            q, qd = site.model.q, site.model.qd
            used, _t, w, peer_ok = rx[tag].take(k, now_ns)
            assert used == k - 1 and peer_ok == (k > 0)
            tau, wave, _r, x, stored = site.model.step(w, f_task)
            out[tag] = encode(WavePacket(k, t, wave.tolist()))
            got["u_m" if tag == "m" else "v_s"].append(wave)
            got[f"q_{tag}"].append(q)
            got[f"tau_{tag}"].append(tau)
            got[f"x_{tag}"].append(x)
            got[f"stored_{tag}"].append(np.array(stored))
            got["f_h" if tag == "m" else "f_e"].append(site.reported_force(f_task, q, qd, tau))
        sent = out
    for name, rows in got.items():
        want = getattr(res, name)
        differs = (np.array(rows).reshape(want.shape) != want).reshape(ticks, -1).any(axis=1)
        assert not differs.any(), f"{name}: differs from tick {np.flatnonzero(differs)[0]} on"
    assert np.abs(res.f_e).max() > 0 and np.abs(res.f_h).max() > 0  # both forces were exercised


def test_the_slave_takes_resets_at_the_operator_rate_and_the_master_its_limits() -> None:
    """The slave applies a reset while its bucket has a token (operator.commands_max_hz, bursts of
    0.2 s); the master applies commands within ``[operator]``; each reports its own summary fields."""
    master, slave = _sites(_scenario("operator.commands_max_hz=10"))
    why = [slave.apply({"kind": "reset"}, 1.0) for _ in range(3)]
    assert why[:2] == [None, None] and why[2] == "more than operator.commands_max_hz resets/s", why
    assert slave.apply({"kind": "reset"}, 1.1) is None  # a token back after 1/10 s
    strong = {"kind": "pulse", "amplitude": np.array([1e3]), "width_s": 0.5}
    assert "operator.force_limit_n" in str(master.apply(strong, 1.0))
    assert master.apply({"kind": "pulse", "amplitude": np.array([1.0]), "width_s": 0.5}, 1.0) is None
    assert master.force(1200, 1.2)[0] == pytest.approx(1.0 + 1.0)  # the scenario's pulse plus this one
    assert list(master.summary()) == ["bad_epoch", "operator"] and master.summary()["operator"]["accepted"] == 1
    assert slave.summary() == {"bad_epoch": 0}
    assert master.follow_epoch(1.0, None) is None  # type: ignore[arg-type]  # the master follows no one


def test_the_loop_module_keeps_its_public_names() -> None:
    """What the rest of the package imports from the loop's module."""
    for name in ("Receiver", "Site", "SiteLoop", "SiteModel", "load_live_scenario", "run_site"):
        assert name in live_site.__all__ and hasattr(live_site, name), name


def test_the_relay_node_keeps_its_state_on_the_object() -> None:
    """channel/node.py: the relay's state lives on RelayNode, not in closure cells of a long function
    (no function defined inside another one)."""
    import ast
    from pathlib import Path

    tree = ast.parse((Path(__file__).resolve().parents[1] / "channel" / "node.py").read_text())
    nested = [
        f"{outer.name} line {inner.lineno}"
        for outer in ast.walk(tree)
        if isinstance(outer, ast.FunctionDef | ast.AsyncFunctionDef)
        for inner in ast.walk(outer)
        if inner is not outer and isinstance(inner, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
    ]
    assert nested == []
    assert any(isinstance(n, ast.ClassDef) and n.name == "RelayNode" for n in tree.body)
