"""The page's controls behind the operator's password (``teleop dashboard --operator-hash FILE``).

Viser has no login of its own. Viewing stays open to whoever reaches the page (``--host``); commanding
needs the password whose scrypt hash FILE holds (``teleop certs`` writes both, shared/runtime/security.py).

- Each browser connection gets its own controls (built on ``client.gui``: widgets that only that
  connection sees, and that only that connection's websocket messages reach), shown disabled under an
  "Operator access" folder with a password field and an "Unlock controls" button.
- The password is checked here, on the server, once per connection (a reload is a new connection,
  locked again): scrypt and a constant-time compare (``teleop.shared.runtime.security.check_password``).
- Wrong passwords are rate limited (:class:`Attempts`): a connection waits 1, 2, 4 … 30 s after each,
  and every wrong one makes all connections wait ``global_s``, so opening more connections does not
  raise the rate (at most one wrong guess per second overall).
- Every command of a connection goes through :meth:`OperatorAccess.publish_for`, which drops it while
  that connection is locked; the hand gizmo (one scene object for all) goes through
  :meth:`OperatorAccess.hand`. A widget re-enabled in the browser or a websocket message written by
  hand changes nothing on the bus.

What this does not do: the page is plain HTTP, so the password crosses the network in clear unless the
page is reached on loopback or through an SSH tunnel (docs/deploy.md, "What protects what").
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from teleop.dashboard.controls import Controls

__all__ = ["Attempts", "OperatorAccess"]

Publish = Callable[[str, dict[str, Any]], None]
MakeControls = Callable[[Any, Publish], Controls]  # (a gui owner: a ClientHandle, its publish) -> Controls


class Attempts:
    """Rate limit of password checks, per key (a connection) and over all keys.

    After the k-th wrong password in a row a key waits ``min(base_s · 2^(k−1), cap_s)``; any wrong
    password makes every key wait at least ``global_s`` from then. Pure: the caller passes the time."""

    def __init__(self, base_s: float = 1.0, cap_s: float = 30.0, global_s: float = 1.0) -> None:
        self.base_s, self.cap_s, self.global_s = base_s, cap_s, global_s
        self._fails: dict[Any, int] = {}
        self._next_s: dict[Any, float] = {}
        self._global_next_s = -math.inf

    def wait_s(self, key: Any, now_s: float) -> float:
        """Seconds until ``key`` may try again (0: now)."""
        return max(0.0, self._next_s.get(key, -math.inf) - now_s, self._global_next_s - now_s)

    def failed(self, key: Any, now_s: float) -> None:
        k = self._fails.get(key, 0) + 1
        self._fails[key] = k
        self._next_s[key] = now_s + min(self.base_s * 2 ** (k - 1), self.cap_s)
        self._global_next_s = now_s + self.global_s

    def succeeded(self, key: Any) -> None:
        self.forget(key)

    def forget(self, key: Any) -> None:
        self._fails.pop(key, None)
        self._next_s.pop(key, None)


@dataclass
class _Client:
    """One browser connection: its own controls and unlock widgets."""

    handle: Any  # viser ClientHandle
    unlocked: bool = False
    controls: Controls | None = None
    note: Any = None
    password: Any = None
    unlock: Any = None
    lock: Any = None
    refused: int = 0
    widgets: list[Any] = field(default_factory=list)


def _inputs(controls: Controls) -> list[Any]:
    """The input widgets of ``controls`` (whatever it holds: sliders, numbers, dropdowns, buttons)."""
    import viser

    return [h for h in vars(controls).values() if isinstance(h, (viser.GuiInputHandle, viser.GuiButtonHandle))]


LOCKED = (
    "**Controls locked.** Viewing is open; to command the rig, enter the operator password "
    "(`operator-password.txt` of the `teleop certs` bundle)."
)
UNLOCKED = "**Controls unlocked** for this page (until it is closed or reloaded)."


class OperatorAccess:
    """Per-connection controls, locked until that connection gives the operator's password.

    The dashboard calls it where it would call one :class:`Controls`: ``mirror``, ``answer``,
    ``n_task``; and ``hand`` (phase, target, client) from the scene."""

    def __init__(
        self, server: Any, publish: Publish, password_hash: str, make_controls: MakeControls, n_task: int = 1
    ) -> None:
        from teleop.shared.runtime.security import check_password_hash

        check_password_hash(password_hash)  # ValueError now, not at the first attempt
        self.server = server
        self._publish = publish
        self._hash = password_hash
        self._make_controls = make_controls
        self._n_task = n_task
        self._lock = threading.Lock()
        self._check_lock = threading.Lock()  # one check at a time: the rate limit cannot be raced
        self._clients: dict[int, _Client] = {}
        self.attempts = Attempts()
        self.refused = 0  # commands dropped because their connection was locked
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)

    # ------------------------------------------------------------ the gate

    def unlocked(self, client_id: int) -> bool:
        with self._lock:
            c = self._clients.get(client_id)
            return c is not None and c.unlocked

    def publish_for(self, client_id: int) -> Publish:
        """The publish function of one connection's controls: a no-op while that connection is locked."""

        def publish(name: str, payload: dict[str, Any]) -> None:
            if self.unlocked(client_id):
                self._publish(name, payload)
            else:
                self._refuse(client_id)

        return publish

    def _refuse(self, client_id: int | None) -> None:
        with self._lock:
            self.refused += 1
            c = self._clients.get(client_id) if client_id is not None else None
            if c is not None:
                c.refused += 1

    def hand(self, phase: str, target: list[float], client: Any) -> bool:
        """The hand gizmo moved by ``client``: through that connection's controls if it is unlocked;
        False (refused) otherwise."""
        cid = getattr(client, "client_id", None)
        with self._lock:
            c = self._clients.get(cid) if cid is not None else None
            controls = c.controls if c is not None and c.unlocked else None
        if controls is None:
            self._refuse(cid)
            return False
        controls.hand(phase, target)
        return True

    # ------------------------------------------------------------ what the dashboard calls

    @property
    def n_task(self) -> int:
        return self._n_task

    @n_task.setter
    def n_task(self, n: int) -> None:
        self._n_task = n
        for c in self._controls():
            c.n_task = n

    def mirror(self, settings: dict[str, Any]) -> None:
        for c in self._controls():
            c.mirror(settings)

    def answer(self, replies: Iterable[dict[str, Any]]) -> None:
        replies = list(replies)
        for c in self._controls():
            c.answer(replies)

    def _controls(self) -> list[Controls]:
        with self._lock:
            return [c.controls for c in self._clients.values() if c.controls is not None]

    # ------------------------------------------------------------ connections (viser's threads)

    def _connect(self, client: Any) -> None:
        cid = int(client.client_id)
        c = _Client(client)
        with self._lock:
            self._clients[cid] = c
        gui = client.gui
        with gui.add_folder("Operator access"):
            c.note = gui.add_markdown(LOCKED)
            c.password = gui.add_text("operator password", initial_value="")
            c.unlock = gui.add_button("Unlock controls")
            c.lock = gui.add_button("Lock controls", visible=False)
        controls = self._make_controls(client, self.publish_for(cid))
        controls.n_task = self._n_task
        c.widgets = _inputs(controls)
        for w in c.widgets:
            w.disabled = True
        with self._lock:
            c.controls = controls
        c.unlock.on_click(lambda event: self._try_unlock(cid, event))
        c.lock.on_click(lambda event: self._relock(cid, event))

    def _disconnect(self, client: Any) -> None:
        cid = int(client.client_id)
        with self._lock:
            c = self._clients.get(cid)
        if c is not None and c.controls is not None:
            c.controls.release_hand()  # while still unlocked: a page closed mid-drag lets go
        with self._lock:
            self._clients.pop(cid, None)
            self.attempts.forget(cid)

    def _try_unlock(self, cid: int, event: Any) -> None:
        with self._lock:
            c = self._clients.get(cid)
        if c is None or getattr(event.client, "client_id", None) != cid:
            return
        typed = str(c.password.value)
        c.password.value = ""  # never left on the page
        with self._check_lock:
            now = time.monotonic()
            wait = self.attempts.wait_s(cid, now)
            if wait > 0:
                c.note.content = f"{LOCKED}\n\n⚠ Too many wrong passwords: try again in {math.ceil(wait)} s."
                return
            ok = bool(typed) and self._check(typed)
            if ok:
                self.attempts.succeeded(cid)
            else:
                self.attempts.failed(cid, time.monotonic())
        if not ok:
            c.note.content = f"{LOCKED}\n\n⚠ Wrong password."
            return
        with self._lock:
            c.unlocked = True
        self._show(c, unlocked=True)

    def _check(self, typed: str) -> bool:
        from teleop.shared.runtime.security import check_password

        return check_password(typed, self._hash)

    def _relock(self, cid: int, event: Any) -> None:
        with self._lock:
            c = self._clients.get(cid)
        if c is None or getattr(event.client, "client_id", None) != cid:
            return
        if c.controls is not None:
            c.controls.release_hand()  # before the gate closes, or the release would be dropped
        with self._lock:
            c.unlocked = False
        self._show(c, unlocked=False)

    @staticmethod
    def _show(c: _Client, unlocked: bool) -> None:
        c.note.content = UNLOCKED if unlocked else LOCKED
        c.password.visible = not unlocked
        c.unlock.visible = not unlocked
        c.lock.visible = unlocked
        for w in c.widgets:
            w.disabled = not unlocked
