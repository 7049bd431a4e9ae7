"""Live uPlot charts over a scrolling window: q_m and q_s (and the ghost q*), tracking error, L(t) with
the loss windows shaded, and the channel energy E_ch with the energy the loss stage generated.

One sample per frame goes into a :class:`dashboard.model.Trace` (30 Hz out of 1 kHz in); the charts
are re-sent at ``chart_hz`` (a few Hz is plenty for a 15 s window and keeps the websocket light).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dashboard.model import Trace

__all__ = ["Charts"]

M_COLORS = ("#eb8c28", "#c0581a")
S_COLORS = ("#3278dc", "#1a4a9a")
G_COLORS = ("#8fb8ff", "#6f98df")


class Charts:
    def __init__(self, server: Any, n_joints: int, window_s: float = 15.0, sample_hz: float = 30.0) -> None:
        self.server = server
        self.n = n_joints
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
        specs = [
            ("q_m, q_s, ghost q*", series_q),
            ("tracking error q_m − q_s", series_e),
            ("loss factor L(t)", series_l),
            ("channel energy", series_en),
        ]
        for title, series in specs:
            scales = dict(x_scale)
            if title.startswith("loss"):
                scales["shade"] = {"auto": False, "range": (0.0, 1.0)}
            h = gui.add_uplot(
                data=tuple(empty for _ in series),
                series=tuple(series),
                title=title,
                scales=scales,
                legend={"show": True, "live": False},
                cursor={"show": False},
                aspect=2.6,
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
