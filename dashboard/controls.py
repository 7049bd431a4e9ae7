"""The dashboard's controls. They only publish (docs/contract.md): loss model, α/T, period and delay go
to ``teleop/<rig>/channel/set`` (the relay validates them and answers on ``channel/settings``); the
force pulse, the hand and reset go to ``teleop/<rig>/operator``, which the master applies at a tick
boundary and logs like any other topic.

The widgets mirror the relay's current settings: each ``channel/settings`` message updates them
(with the update marked as coming from the server, so it is not sent back as a request).
"""

from __future__ import annotations

import itertools
import secrets
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

from teleop.shared.core.config import LOSS_APPLY, LOSS_MODELS, OperatorCfg
from teleop.shared.core.numbers import finite_float

__all__ = ["Controls"]

Publish = Callable[[str, dict[str, Any]], None]
HAND_MIN_INTERVAL_S = 0.05


def _times(v: float | None, k: float) -> float | None:
    return None if v is None else v * k


class Controls:
    """The page's controls. The pulse inputs take their ranges from ``limits`` (the shipped
    ``[operator]`` limits unless given); the master enforces its scenario's own (master_site/operator.py)."""

    def __init__(self, server: Any, publish: Publish, n_task: int, limits: OperatorCfg | None = None) -> None:
        self.server = server
        self.publish = publish
        self.n_task = n_task
        self._ids = itertools.count(1)
        self._id_prefix = f"dashboard-{secrets.token_hex(3)}"  # two dashboards never share an id
        self._lock = threading.Lock()
        self.last_request: dict[str, Any] | None = None
        self.last_reply: str = ""
        self._hand_last_send = 0.0
        self.hand_active = False
        gui = server.gui
        with gui.add_folder("Channel (relay runtime settings)"):
            self.model = gui.add_dropdown("loss model", LOSS_MODELS, initial_value="pulse")
            self.apply = gui.add_dropdown("apply", LOSS_APPLY, initial_value="scale")
            self.rate = gui.add_slider("α/T (loss rate)", min=0.0, max=0.5, step=0.005, initial_value=0.02)
            self.period = gui.add_slider("period T (s)", min=0.5, max=30.0, step=0.5, initial_value=10.0)
            self.delay = gui.add_slider("delay (ms, one way)", min=0.0, max=500.0, step=5.0, initial_value=0.0)
            self.reply = gui.add_markdown("relay: –")
        lim = limits or OperatorCfg()
        with gui.add_folder("Operator"):
            f_max, w_max = lim.force_limit_n, lim.pulse_max_width_s
            self.amplitude = gui.add_number("pulse force (N)", initial_value=1.0, min=-f_max, max=f_max, step=0.1)
            self.width = gui.add_number("pulse width (s)", initial_value=0.5, min=0.01, max=w_max, step=0.05)
            self.pulse = gui.add_button("Force pulse on master")
            self.reset = gui.add_button("Reset rig")
            gui.add_markdown("Drag the yellow handle above the master: a spring–damper pulls the master toward it.")
        self.model.on_update(lambda e: self._set(e, {"model": self.model.value}))
        self.apply.on_update(lambda e: self._set(e, {"apply": self.apply.value}))
        self.rate.on_update(lambda e: self._set(e, {"rate": float(self.rate.value)}))
        self.period.on_update(lambda e: self._set(e, {"period_s": float(self.period.value)}))
        self.delay.on_update(lambda e: self._set(e, {"delay_s": float(self.delay.value) / 1000.0}))
        self.pulse.on_click(lambda e: self.force_pulse())
        self.reset.on_click(lambda e: self.publish("operator", {"kind": "reset"}))

    # ------------------------------------------------------------ outgoing

    def _set(self, event: Any, change: dict[str, Any]) -> None:
        if event.client is None:  # a mirror update from channel/settings, not a person
            return
        req = {**change, "id": f"{self._id_prefix}-{next(self._ids)}"}
        with self._lock:
            self.last_request = req
        self.publish("channel/set", req)

    def force_pulse(self) -> None:
        """Publish the pulse the inputs show, inside their ranges (a value typed past them is sent at
        the range's end; the master rejects what breaks its own limits)."""
        amp = min(max(float(self.amplitude.value), self.amplitude.min), self.amplitude.max)
        width = min(max(float(self.width.value), self.width.min), self.width.max)
        self.publish("operator", {"kind": "pulse", "amplitude": [amp] * self.n_task, "width_s": width})

    def hand(self, phase: str, target: list[float]) -> None:
        """The gizmo moved: a spring–damper from ``target`` to the master. Moves are sent at most every
        ``HAND_MIN_INTERVAL_S`` (the master logs each one as an event); grabbing and letting go always."""
        now = time.monotonic()
        active = phase != "end"
        with self._lock:
            if phase == "update" and now - self._hand_last_send < HAND_MIN_INTERVAL_S:
                return
            self._hand_last_send = now
            self.hand_active = active
        self.publish("operator", {"kind": "handle", "target": target, "active": active})

    def release_hand(self) -> None:
        """Let go (a page closed in the middle of a drag must not leave the master tied to the hand)."""
        with self._lock:
            was = self.hand_active
            self.hand_active = False
        if was:
            self.publish("operator", {"kind": "handle", "active": False})

    # ------------------------------------------------------------ incoming

    def mirror(self, settings: dict[str, Any]) -> None:
        """Show the relay's current settings in the widgets."""
        loss = settings.get("loss", {})
        if not isinstance(loss, dict):
            return
        if loss.get("model") in LOSS_MODELS:
            self.model.value = loss["model"]
        if loss.get("apply") in LOSS_APPLY:
            self.apply.value = loss["apply"]
        # A value beyond a slider's range shows at its end (the status line has the true one).
        for widget, v in (
            (self.rate, finite_float(loss.get("rate"))),
            (self.period, finite_float(loss.get("period_s"))),
            (self.delay, _times(finite_float(settings.get("delay_s")), 1000.0)),
        ):
            if v is not None:
                widget.value = min(max(v, widget.min), widget.max)

    def answer(self, replies: Iterable[dict[str, Any]]) -> None:
        """Show the relay's answer to our newest request, if it is among ``replies`` (the relay's
        recent ``channel/settings`` messages that answer a request: they carry its ``id``)."""
        with self._lock:
            want = self.last_request.get("id") if self.last_request is not None else None
        reply = next((r for r in reversed(list(replies)) if want and r.get("id") == want), None)
        if reply is not None:
            ok = reply.get("ok", True)
            text = "relay: applied ✓" if ok else f"relay: rejected — {reply.get('error', '')}"
            if text != self.last_reply:
                self.last_reply = text
                self.reply.content = text
