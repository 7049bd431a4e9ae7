"""Live uPlot charts over a scrolling window: q_m and q_s (and the ghost q*), tracking error, L(t) with
the loss windows shaded, and the channel energy E_ch with the energy the loss stage generated.

One sample per frame goes into a :class:`teleop.dashboard.model.Trace` (30 Hz out of 1 kHz in); the charts
are re-sent at ``chart_hz`` (a few Hz is plenty for a 15 s window and keeps the websocket light).

Axes: every axis is labelled with its quantity and unit. uPlot prints tick values with the browser's
number format (at most three decimals), so a tick step below 0.001 prints as repeated "0": the steps
are limited to :data:`Y_INCRS` (≥ 0.001) and each y scale spans at least :data:`Y_MIN_SPAN` (soft
limits, a uPlot range config: the data widens it, it never clips the data), so a millimetre of error
reads as a small wiggle on a ±1 cm axis with readable ticks. The y axes are wide enough for "−0.025".
"""

from __future__ import annotations

from typing import Any

import numpy as np

from teleop.dashboard.model import Trace

__all__ = ["Charts"]

# tick steps uPlot may choose on the y axes: its own (1, 2, 2.5, 5 per decade), those that print in
# three decimals (0.001 … 5·10⁶; not 0.0025)
Y_INCRS = tuple(
    v for v in (round(m * 10.0**e, 4) for e in range(-3, 7) for m in (1.0, 2.0, 2.5, 5.0)) if round(v, 3) == v
)
Y_MIN_SPAN = {"position": 0.01, "error": 0.01, "L": 1.0, "energy": 0.01}  # each y scale reaches ± this (L, E: 0 … this)
Y_AXIS_PX = 54  # room for "−0.025" at uPlot's 12 px font

M_COLORS = ("#eb8c28", "#c0581a")
S_COLORS = ("#3278dc", "#1a4a9a")
G_COLORS = ("#8fb8ff", "#6f98df")


class Charts:
    def __init__(
        self, server: Any, n_joints: int, window_s: float = 15.0, sample_hz: float = 30.0, unit: str = "m"
    ) -> None:
        """Four charts in ``server``'s GUI (inside the caller's container); ``unit`` is the joints' (``m``
        for the cart, ``rad`` for the arm)."""
        self.server = server
        self.n = n_joints
        self.unit = unit
        self.window_s = window_s
        # columns: q_m (n), q_s (n), ghost (n), e (n), L, L_to_master, shade, E_ch, generated
        self.trace = Trace(4 * n_joints + 5, int(window_s * sample_hz * 1.5) + 16)
        self.handles: list[Any] = []
        self._build()

    def _build(self) -> None:
        import viser.uplot as up

        gui = self.server.gui
        n = self.n
        x_scale: dict[str, up.Scale] = {"x": {"time": False, "auto": True}}
        empty = np.zeros(2)
        jl = [""] if n == 1 else [f"{j + 1}" for j in range(n)]

        def s(label: str, stroke: str, **kw: Any) -> up.Series:
            return {"label": label, "stroke": stroke, "width": 1.5, **kw}  # type: ignore[typeddict-item]

        series_q: list[Any] = [{"label": "t (s)"}]
        series_q += [s(f"q_m{jl[j]}", M_COLORS[j]) for j in range(n)]
        series_q += [s(f"q_s{jl[j]}", S_COLORS[j]) for j in range(n)]
        series_q += [s(f"q*{jl[j]} (ghost)", G_COLORS[j], dash=(4.0, 3.0)) for j in range(n)]
        series_e: list[Any] = [{"label": "t (s)"}] + [s(f"q_m{jl[j]} − q_s{jl[j]}", M_COLORS[j]) for j in range(n)]
        series_l: list[Any] = [
            {"label": "t (s)"},
            s("L →slave", "#2a9d4a"),
            s("L →master", "#7a5ad0"),
            {
                "label": "lost",
                "stroke": "rgba(235,40,40,0.5)",
                "fill": "rgba(235,40,40,0.3)",
                "width": 1,  # uPlot draws no fill for a series of width 0
                "scale": "shade",
                "points": {"show": False},
            },
        ]
        series_en: list[Any] = [{"label": "t (s)"}, s("E_ch", "#2a7ab0"), s("generated", "#d03030")]
        u = self.unit
        specs = [
            (f"position q_m, q_s, ghost q* ({u})", series_q, f"q ({u})", "position", True),
            (f"tracking error q_m − q_s ({u})", series_e, f"error ({u})", "error", True),
            ("loss factor L(t) (1 = no loss)", series_l, "L", "L", False),
            ("channel energy (J)", series_en, "E (J)", "energy", False),
        ]
        no_ticks: up.Axis_Ticks = {"show": False}
        x_axis: up.Axis = {"label": "rig time t (s)", "labelSize": 16, "size": 24, "ticks": no_ticks}
        for title, series, y_label, kind, signed in specs:
            scales = dict(x_scale)
            span = Y_MIN_SPAN[kind]
            scales["y"] = {
                "auto": True,
                "range": {
                    "min": {"pad": 0.1, "soft": -span if signed else 0.0, "mode": 1},
                    "max": {"pad": 0.1, "soft": span, "mode": 1},
                },
            }
            if kind == "L":
                scales["shade"] = {"auto": False, "range": (0.0, 1.0)}
            y_axis: up.Axis = {
                "label": y_label,
                "labelSize": 16,
                "size": Y_AXIS_PX,
                "incrs": Y_INCRS,
                "ticks": no_ticks,
            }
            h = gui.add_uplot(
                data=tuple(empty for _ in series),
                series=tuple(series),
                title=title,
                scales=scales,
                axes=(x_axis, y_axis),
                legend={"show": True, "live": False},
                cursor={"show": False},
                aspect=2.4,
                padding=(10, 24, 0, 0),  # room above the plot for the top tick's value
            )
            self.handles.append(h)

    def clear(self) -> None:
        self.trace.clear()

    def add(
        self,
        t: float,
        q_m: np.ndarray,
        q_s: np.ndarray,
        ghost: np.ndarray | None,
        level: float,
        level_to_master: float,
        lossy: bool,
        energy: float,
        generated: float,
    ) -> None:
        last = self.trace.last_t
        if last is not None and t < last:
            self.trace.clear()  # rig time went back: a new run
        g = ghost if ghost is not None else q_m
        self.trace.append(
            t,
            np.concatenate(
                [q_m, q_s, g, q_m - q_s, [level, level_to_master, 1.0 if lossy else 0.0, energy, generated]]
            ),
        )

    def send(self) -> None:
        t, y = self.trace.arrays(self.window_s)
        if len(t) < 2:
            return
        n = self.n
        t32 = t.astype(np.float64)
        y32 = y.astype(np.float32)
        cols = [
            [y32[j] for j in range(3 * n)],
            [y32[3 * n + j] for j in range(n)],
            [y32[4 * n], y32[4 * n + 1], y32[4 * n + 2]],
            [y32[4 * n + 3], y32[4 * n + 4]],
        ]
        with self.server.atomic():
            for h, c in zip(self.handles, cols, strict=True):
                h.data = (t32, *c)

    def remove(self) -> None:
        for h in self.handles:
            h.remove()
        self.handles = []
