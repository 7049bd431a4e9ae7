"""The dashboard's controls behind the operator password (dashboard/access.py, ``--operator-hash``).

- The password hash of ``teleop certs`` and the rate limit of wrong guesses, as pure functions.
- A real dashboard process on a real rig (``teleop up --no-dashboard``), driven by hand-written viser
  clients: websockets that speak viser's wire format and ignore what the page shows disabled. A locked
  connection's button clicks, slider moves and hand drags never reach the bus (a zenoh subscriber on
  ``operator`` and ``channel/set`` sees nothing); a wrong password, and a right one sent too soon
  after it, leave it locked; the right password unlocks that connection only (another connection,
  even one that sends the unlocked one's widget ids, still changes nothing), and locking it again
  closes the gate. The same commands from the unlocked connection do reach the bus, so the probe can
  tell the difference.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import textwrap
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from teleop.dashboard.access import Attempts
from teleop.shared.runtime.security import check_password, check_password_hash, hash_password, write_bundle
from tests.live_util import Proc, Rig, endpoint, rig_name, wait_until

# --- pure: the hash and the rate limit ------------------------------------------------------------


def test_password_hash_round_trip_and_tampering() -> None:
    h = hash_password("correct horse")
    assert check_password("correct horse", h)
    assert not check_password("correct hors", h)
    assert not check_password("", h)
    assert hash_password("correct horse") != h  # a fresh salt each time
    parts = h.split("$")
    other_key = hash_password("something else").split("$")[5]
    assert not check_password("correct horse", "$".join([*parts[:5], other_key]))
    for bad in ("", "plain-text-password", "scrypt$16384$8$1$c2FsdA", "bcrypt$1$2$3$4$5", "scrypt$x$8$1$AA$AA"):
        with pytest.raises(ValueError):
            check_password_hash(bad)
    with pytest.raises(ValueError, match="out of range"):  # a file cannot make one check cost gigabytes
        check_password_hash(h.replace("$16384$", "$1073741824$", 1))


def test_attempts_back_off_per_key_and_bound_all_keys() -> None:
    a = Attempts(base_s=1.0, cap_s=30.0, global_s=1.0)
    assert a.wait_s("x", 0.0) == 0.0
    a.failed("x", 0.0)
    assert a.wait_s("x", 0.5) == pytest.approx(0.5)
    assert a.wait_s("y", 0.5) == pytest.approx(0.5)  # every key waits after any wrong guess
    assert a.wait_s("y", 1.0) == 0.0
    a.failed("x", 1.0)
    a.failed("x", 3.0)
    assert a.wait_s("x", 3.0) == pytest.approx(4.0)  # 1, 2, 4 s
    for k in range(10):
        a.failed("x", 100.0 * k)
    assert a.wait_s("x", 900.0) == pytest.approx(30.0)  # capped
    a.succeeded("x")
    assert a.wait_s("x", 10_000.0) == 0.0
    # many connections, one wrong guess each as soon as allowed: at most one per second overall
    b, now, guesses = Attempts(global_s=1.0), 0.0, 0
    while now < 60.0:
        for key in range(50):
            if b.wait_s(key, now) == 0.0:
                b.failed(key, now)
                guesses += 1
        now += 0.01
    assert guesses <= 61


@pytest.mark.live
def test_a_bad_hash_file_is_one_line_and_exit_2(tmp_path: Path) -> None:
    from tests.cli_util import teleop

    bad = tmp_path / "operator.hash"
    bad.write_text("hunter2\n")  # the password itself, not its hash
    for path, why in ((tmp_path / "missing.hash", "cannot read it"), (bad, "not a password hash")):
        res = teleop("dashboard", "--operator-hash", str(path), "--connect", "tcp/127.0.0.1:9", timeout=60)
        lines = res.stderr.strip().splitlines()
        assert res.returncode == 2 and len(lines) == 1, res.stderr
        assert f"--operator-hash {path}: {why}" in lines[0]


# --- live: a real dashboard, hand-written clients --------------------------------------------------

SCENARIO = """\
    title = "dashboard access test"
    [run]
    rate_hz = 250
    [robot]
    model = "mass"
    mass = 1.0
    [master]
    q0 = [0.0]
    [slave]
    q0 = [0.0]
    [control]
    b = 1.2
    lam = 1.0
    [operator]
    kind = "none"
    [environment]
    kind = "msd"
    damping = 1.0
    stiffness = 2.0
    [channel.loss]
    model = "pulse"
    apply = "drop"
    period_s = 1.0
    rate = 0.0
"""


class PageClient:
    """A viser client written by hand: the websocket and wire format of viser 1.1.1 (server → client:
    16-byte sizes, zstd-compressed msgpack ``{"messages": [...]}``; client → server: one msgpack object
    with its ``type``). It sends whatever it is told, disabled or not, with any widget id."""

    def __init__(self, url: str) -> None:
        import viser
        from websockets.sync.client import connect

        self.ws = connect(url.replace("http://", "ws://"), subprotocols=[f"viser-v{viser.__version__}"], max_size=None)  # type: ignore[list-item]
        self.lock = threading.Lock()
        self.widgets: dict[str, dict[str, Any]] = {}  # uuid → {"type", "props", "value"}
        self.nodes: set[str] = set()  # scene node names
        self.closed = False
        self.thread = threading.Thread(target=self._receive, daemon=True)
        self.thread.start()
        self.send(
            "ViewerCameraMessage",
            wxyz=[1.0, 0.0, 0.0, 0.0],
            position=[0.0, -4.0, 1.0],
            fov=1.3,
            near=0.01,
            far=100.0,
            image_height=800,
            image_width=1200,
            look_at=[0.0, 0.0, 0.0],
            up_direction=[0.0, 0.0, 1.0],
        )  # a viser client counts as connected from its first camera message

    def _receive(self) -> None:
        import msgspec
        import zstandard

        unzip = zstandard.ZstdDecompressor()
        try:
            while True:
                raw = self.ws.recv()
                assert isinstance(raw, bytes)
                size, packed = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
                body = msgspec.msgpack.decode(unzip.decompress(raw[16 : 16 + packed], max_output_size=size))
                with self.lock:
                    for m in body["messages"]:
                        self._take(m)
        except Exception:
            self.closed = True

    def _take(self, m: dict[str, Any]) -> None:
        kind = m.get("type", "")
        if kind.startswith("Gui") and kind.endswith("Message") and "uuid" in m and "props" in m:
            self.widgets[m["uuid"]] = {"type": kind, "props": dict(m["props"]), "value": m.get("value")}
        elif kind == "GuiUpdateMessage" and m.get("uuid") in self.widgets:
            w = self.widgets[m["uuid"]]
            for k, v in m["updates"].items():
                if k == "value":
                    w["value"] = v
                else:
                    w["props"][k] = v
        elif kind == "TransformControlsMessage":
            self.nodes.add(m["name"])

    def send(self, kind: str, **fields: Any) -> None:
        import msgspec

        self.ws.send(msgspec.msgpack.encode({"type": kind, **fields}))

    def uuid(self, label: str, timeout_s: float = 30.0) -> str:
        """The id of this connection's widget labelled ``label`` (waits for it to arrive)."""
        found: list[str] = []

        def look() -> bool:
            with self.lock:
                found[:] = [u for u, w in self.widgets.items() if w["props"].get("label") == label]
            return bool(found)

        wait_until(look, timeout_s, f"the widget {label!r}")
        assert len(found) == 1, (label, found)
        return found[0]

    def props(self, label: str) -> dict[str, Any]:
        u = self.uuid(label)
        with self.lock:
            return dict(self.widgets[u]["props"])

    def text(self) -> str:
        """Every markdown this connection shows, joined."""
        with self.lock:
            return "\n".join(str(w["props"].get("_markdown", "")) for w in self.widgets.values())

    def click(self, label: str, uuid: str | None = None) -> None:
        """Click the button labelled ``label`` (or with id ``uuid``, whoever's it is)."""
        u = uuid or self.uuid(label)
        self.send("GuiUpdateMessage", uuid=u, updates={"disabled": False})  # as if re-enabled in the page
        self.send("GuiUpdateMessage", uuid=u, updates={"value": True})

    def set(self, label: str, value: Any) -> None:
        u = self.uuid(label)
        self.send("GuiUpdateMessage", uuid=u, updates={"disabled": False})
        self.send("GuiUpdateMessage", uuid=u, updates={"value": value})

    def drag_hand(self, x: float) -> None:
        from teleop.dashboard.scene import HAND_ABOVE_CART
        from teleop.shared.core.scene_style import Z_M

        wait_until(lambda: "/hand" in self.nodes, 60, "the hand gizmo")
        self.send("TransformControlsDragStartMessage", name="/hand", owner="")
        for f in (0.25, 0.5, 0.75, 1.0):
            pos = [f * x, 0.0, Z_M + HAND_ABOVE_CART]
            self.send("TransformControlsUpdateMessage", name="/hand", wxyz=[1.0, 0.0, 0.0, 0.0], position=pos, owner="")
            time.sleep(0.08)  # the dashboard sends a hand move at most every 50 ms
        self.send("TransformControlsDragEndMessage", name="/hand", owner="")

    def unlock(self, password: str) -> None:
        self.set("operator password", password)
        time.sleep(0.1)
        self.click("Unlock controls")

    def close(self) -> None:
        self.ws.close()


class Bus:
    """The test's own zenoh session: everything published on ``operator`` and ``channel/set``."""

    def __init__(self, router: str, rig: str) -> None:
        from teleop.shared.runtime.session import BusSettings, open_session

        ns = argparse.Namespace(rig=rig, mode="peer", connect=[router], listen=[], zenoh_config=None)
        self.session = open_session(BusSettings.of(ns))
        self.lock = threading.Lock()
        self.got: list[tuple[str, dict[str, Any]]] = []
        self.subs = [
            self.session.declare_subscriber(f"teleop/{rig}/{name}", self._cb(name))
            for name in ("operator", "channel/set")
        ]

    def _cb(self, name: str) -> Any:
        def on(sample: Any) -> None:
            with self.lock:
                self.got.append((name, json.loads(sample.payload.to_bytes())))

        return on

    def take(self) -> list[tuple[str, dict[str, Any]]]:
        with self.lock:
            out, self.got = self.got, []
        return out

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()


@dataclass
class Page:
    url: str
    password: str
    bus: Bus
    dashboard: Proc
    procs: Rig


@pytest.fixture(scope="module")
def page() -> Iterator[Page]:
    from teleop.shared.runtime.ports import free_port

    tmp = Path(tempfile.mkdtemp(prefix="teleop-access-"))
    scenario = tmp / "scenario.toml"
    scenario.write_text(textwrap.dedent(SCENARIO))
    certs = write_bundle(tmp / "certs")
    rig, router, port = rig_name("acc"), endpoint(), free_port()
    procs = Rig(tmp)
    bus: Bus | None = None
    try:
        procs.start(
            "up",
            "up",
            str(scenario),
            "--no-dashboard",
            "--rig",
            rig,
            "--router-listen",
            router,
            "--log",
            str(tmp / "live.mcap"),
        )
        dash = procs.start(
            "dashboard", "dashboard", "--rig", rig, "--connect", router, "--port", str(port),
            "--scenario", str(scenario), "--operator-hash", str(certs.operator_hash),
        )  # fmt: skip
        wait_until(lambda: "teleop dashboard: rig" in dash.stderr() or not dash.alive(), 60, "the dashboard's URL")
        assert dash.alive(), dash.stderr()
        assert "controls need the operator password" in dash.stderr(), dash.stderr()
        bus = Bus(router, rig)
        time.sleep(1.0)  # the test's subscriptions reach the dashboard's session
        yield Page(f"http://127.0.0.1:{port}", certs.operator_password.read_text().strip(), bus, dash, procs)
        assert dash.alive(), dash.stderr()
    finally:
        if bus is not None:
            bus.close()
        procs.close()
        shutil.rmtree(tmp, ignore_errors=True)


def _everything(c: PageClient, rate: float = 0.3, model: str = "fejer") -> None:
    """Every control of the page, as fast as a script can. (A refused change stays in the connection's
    widget until the relay's settings are mirrored back, so a later test changes to other values.)"""
    c.click("Force pulse on master")
    c.click("Reset rig")
    c.set("α/T (loss rate)", rate)
    c.set("loss model", model)
    c.drag_hand(0.4)


def _quiet(bus: Bus, s: float = 1.5) -> list[tuple[str, dict[str, Any]]]:
    time.sleep(s)
    return bus.take()


@pytest.mark.live
def test_a_locked_page_cannot_command_and_the_password_unlocks_only_its_own(page: Page) -> None:
    bus = page.bus
    a = PageClient(page.url)
    b = PageClient(page.url)
    try:
        a.uuid("Unlock controls")
        assert "Controls locked" in a.text()
        assert a.props("Force pulse on master").get("disabled") is True  # shown disabled
        bus.take()

        # locked: nothing of it reaches the bus
        _everything(a)
        assert _quiet(bus) == []

        # a wrong password, then the right one too soon after it: still locked
        a.unlock("not-the-password")
        wait_until(lambda: "Wrong password" in a.text(), 10, "the page to say the password is wrong")
        a.unlock(page.password)
        wait_until(lambda: "Too many wrong passwords" in a.text(), 10, "the rate limit")
        a.click("Force pulse on master")
        assert _quiet(bus, 0.5) == []
        assert a.props("operator password").get("visible", True) is True

        # the right password, after the wait: this connection commands
        time.sleep(2.0)
        a.unlock(page.password)
        wait_until(lambda: "Controls unlocked" in a.text(), 10, "the controls to unlock")
        assert a.props("Force pulse on master").get("disabled") is False
        assert a.widgets[a.uuid("operator password")]["value"] == ""  # not left in the page
        _everything(a, 0.25, "fourier")
        wait_until(
            lambda: {k.get("kind") for n, k in bus.got if n == "operator"} >= {"pulse", "reset", "handle"},
            10,
            "a's commands",
        )
        let_go = ("operator", {"kind": "handle", "target": [0.4], "active": False})
        wait_until(lambda: let_go in bus.got, 10, "a letting go of the hand")
        wait_until(lambda: sum(n == "channel/set" for n, _ in bus.got) >= 2, 10, "a's channel settings")
        got = bus.take()
        assert any(n == "channel/set" and d.get("rate") == 0.25 for n, d in got), got
        assert any(n == "channel/set" and d.get("model") == "fourier" for n, d in got), got

        # another connection stays locked, even with the unlocked one's widget ids
        pulse_of_a = a.uuid("Force pulse on master")
        b.click("Force pulse on master", uuid=pulse_of_a)
        _everything(b)
        assert _quiet(bus) == []

        # locked again: the gate closes
        a.click("Lock controls")
        wait_until(lambda: "Controls locked" in a.text(), 10, "the controls to lock")
        bus.take()
        _everything(a, 0.1, "bernoulli")
        assert _quiet(bus) == []
    finally:
        a.close()
        b.close()
    assert page.dashboard.alive(), page.dashboard.stderr()
