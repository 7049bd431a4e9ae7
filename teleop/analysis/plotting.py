"""Figures: the overview of a log (``teleop plot``) and the paper's simulation figures (``teleop figures``).

Drawing only: each function takes arrays already loaded or simulated and returns a
:class:`matplotlib.figure.Figure`. No pyplot, so no display and no global figure state; PNGs are
rendered by the Agg canvas. Units: positions m (the 1-DOF ``mass`` robot) or rad (``planar2r``), forces N,
waves √W (u = (F + b r)/√(2b), so u²/2 is a power), energies J, time s of rig time.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import NDArray

from teleop.shared.core.loss import PERIODIC_FORMS, loss_form

if TYPE_CHECKING:
    from teleop.shared.core.config import Scenario
    from teleop.shared.core.sim import SimResult
    from teleop.shared.log.logdata import RigLog, Stream

__all__ = [
    "fig_forms",
    "fig_pulse",
    "fig_pulse_response",
    "fig_tracking",
    "fig_waves",
    "log_overview",
    "save",
]

F64 = NDArray[np.float64]
MASTER, SLAVE, CHANNEL, GEN, REF = "tab:blue", "tab:orange", "tab:green", "tab:red", "0.55"
WAVE_UNIT = "√W"
LOSS_SHADE = {"color": "tab:red", "alpha": 0.12, "lw": 0}
Share = bool | Literal["none", "all", "row", "col"]
Corner = Literal["", "upper right", "upper left", "lower left", "lower right"]


def _figure(
    rows: int,
    cols: int = 1,
    *,
    width_in: float = 9.0,
    row_in: float = 2.0,
    sharex: Share = True,
    sharey: Share = False,
    title: str = "",
) -> tuple[Figure, NDArray[Any]]:
    fig = Figure(figsize=(width_in, 0.6 + row_in * rows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.asarray(fig.subplots(rows, cols, sharex=sharex, sharey=sharey, squeeze=False))
    if title:
        fig.suptitle(title, fontsize=11)
    for ax in axes.flat:
        ax.grid(True, lw=0.4, alpha=0.5)
    return fig, axes


def save(fig: Figure, path: str | Path, dpi: int = 110) -> Path:
    """Write a PNG (parent directories created)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=dpi)
    return p


def _joint(name: str, j: int, n: int) -> str:
    return name if n == 1 else f"{name}[{j}]"


def _q_unit(s: Scenario | None = None, x_equals_q: bool | None = None) -> str:
    if s is not None:
        return "m" if s.master.robot.model == "mass" else "rad"
    return "m" if x_equals_q else "rad"


def loss_windows(s: Scenario) -> list[tuple[float, float]]:
    """[start, end) of every loss window of a periodic form within the run (none otherwise)."""
    c = s.channel.loss
    if c.model not in PERIODIC_FORMS or c.rate <= 0:
        return []
    dur = s.run.duration_s
    k0 = int(np.floor(-c.phase_s / c.period_s))
    out = []
    for k in range(k0, k0 + int(np.ceil(dur / c.period_s)) + 2):
        a = c.phase_s + k * c.period_s
        b = a + c.rate * c.period_s
        if b > 0 and a < dur:
            out.append((max(a, 0.0), min(b, dur)))
    return out


def _shade(axes: Sequence[Axes] | NDArray[Any], windows: list[tuple[float, float]], label_first: bool = True) -> None:
    for i, ax in enumerate(np.asarray(axes).flat):
        for k, (a, b) in enumerate(windows):
            ax.axvspan(a, b, label="loss window" if (k == 0 and i == 0 and label_first) else None, **LOSS_SHADE)


def _legend(ax: Axes, inside: Corner = "") -> None:
    """Above the axes, right-aligned, one row (titles sit on the left), so it never hides data;
    ``inside`` puts it in that corner of the axes instead."""
    handles, _labels = ax.get_legend_handles_labels()
    if not handles:
        return
    if inside:
        ax.legend(fontsize=8, loc=inside, framealpha=0.85)
    else:
        ax.legend(
            fontsize=8,
            loc="lower right",
            bbox_to_anchor=(1.0, 1.0),
            ncols=min(len(handles), 4),
            frameon=False,
            borderaxespad=0.1,
            handlelength=1.8,
            columnspacing=1.2,
        )


def _loss_text(s: Scenario) -> str:
    c = s.channel.loss
    if c.model == "none" or (c.model in PERIODIC_FORMS and c.rate == 0):
        return "no loss (α/T = 0)"
    if c.model in PERIODIC_FORMS:
        extra = f", N = {c.terms}" if c.model != "pulse" else ""
        return f"L(t) = {c.model}, α/T = {c.rate:g}, T = {c.period_s:g} s{extra}, {c.apply}"
    return f"loss {c.model}, {c.apply}"


# ---------------------------------------------------------------- teleop plot: one log


def _gapped(t: F64, y: F64, seq: NDArray[Any] | None) -> tuple[F64, F64]:
    """Insert NaN where seq jumps (dropped packets), so lines break instead of bridging the gap."""
    if seq is None or seq.dtype.kind not in "iu" or t.size < 2:
        return t, y
    cut = np.flatnonzero(np.diff(seq) > 1) + 1
    if cut.size == 0:
        return t, y
    t2 = np.insert(t.astype(np.float64), cut, np.nan)
    y2 = np.insert(y.astype(np.float64), cut, np.nan, axis=0)
    return t2, y2


def _wave(s: Stream | None) -> tuple[F64, F64] | None:
    if s is None or not (s.has("t") and s.has("wave")):
        return None
    return _gapped(s.t, s.vec("wave"), s["seq"] if s.has("seq") else None)


def log_overview(rig: RigLog, title: str = "") -> Figure:
    """Six panels over rig time: positions, tracking error, the waves before/after the channel in
    each direction, L(t), and the channel's energy ledger with what the loss stage generated."""
    from teleop.shared.log.logdata import aligned_positions

    fig, ax = _figure(6, row_in=1.9, title=title)
    ms, ss, st = rig.get("master/state"), rig.get("slave/state"), rig.get("channel/stats")
    x_eq_q = (
        ms is not None
        and ms.has("x")
        and ms.has("q")
        and ms.vec("x").shape == ms.vec("q").shape
        and bool(np.allclose(ms.vec("x"), ms.vec("q"), equal_nan=True))
    )
    unit = _q_unit(x_equals_q=x_eq_q)

    a = ax[0, 0]
    for s, who, color in ((ms, "m", MASTER), (ss, "s", SLAVE)):
        if s is not None and s.has("q"):
            q = s.vec("q")
            for j in range(q.shape[1]):
                a.plot(
                    s.t,
                    q[:, j],
                    color=color,
                    ls="-" if j == 0 else "--",
                    lw=1.1,
                    label=_joint(f"q_{who}", j, q.shape[1]),
                )
    a.set_ylabel(f"position ({unit})")
    a.set_title("positions", fontsize=9, loc="left")

    a = ax[1, 0]
    pos = aligned_positions(rig)
    if pos is not None:
        t, q_m, q_s = pos
        e = q_m - q_s
        for j in range(e.shape[1]):
            a.plot(t, e[:, j], color="k", ls="-" if j == 0 else "--", lw=1.0, label=_joint("q_m − q_s", j, e.shape[1]))
    a.set_ylabel(f"error ({unit})")
    a.set_title("tracking error", fontsize=9, loc="left")

    for a, (before, after, nb, na, cb, ca, what) in zip(
        ax[2:4, 0],
        (
            (
                "master/wave",
                "channel/to_slave",
                "u_m",
                "u_s",
                MASTER,
                SLAVE,
                "master → slave: before / after the channel",
            ),
            (
                "slave/wave",
                "channel/to_master",
                "v_s",
                "v_m",
                SLAVE,
                MASTER,
                "slave → master: before / after the channel",
            ),
        ),
        strict=True,
    ):
        for name, label, color, lw, alpha in (
            (before, f"{nb} (sent)", cb, 2.6, 0.45),
            (after, f"{na} (delivered)", ca, 1.0, 1.0),
        ):
            w = _wave(rig.get(name))
            if w is None:
                continue
            for j in range(w[1].shape[1]):
                a.plot(
                    w[0],
                    w[1][:, j],
                    color=color,
                    lw=lw,
                    ls="-" if j == 0 else "--",
                    label=_joint(label, j, w[1].shape[1]),
                    alpha=alpha,
                )
        a.set_ylabel(f"wave ({WAVE_UNIT})")
        a.set_title(f"{what} (at the time each packet was made)", fontsize=9, loc="left")

    a = ax[4, 0]
    model = ""
    if st is not None:
        if st.has("L"):
            a.plot(st.t, st.num("L"), color=SLAVE, lw=1.0, label="L (to slave)")
        if st.has("L_to_master"):
            a.plot(st.t, st.num("L_to_master"), color=MASTER, lw=0.9, ls="--", label="L (to master)")
        if st.has("model") and len(st):
            model = str(st["model"][-1])
    else:
        for name, color, lab in (
            ("channel/to_slave", SLAVE, "L (to slave)"),
            ("channel/to_master", MASTER, "L (to master)"),
        ):
            s = rig.get(name)
            if s is not None and s.has("L"):
                a.plot(*_gapped(s.t, s.num("L"), s["seq"] if s.has("seq") else None), color=color, lw=0.9, label=lab)
    a.axhline(1.0, color=REF, lw=0.6, ls=":")
    a.axhline(0.0, color=REF, lw=0.6, ls=":")
    a.set_ylabel("L (–)")
    a.set_title("loss factor L(t)" + (f" — model {model}" if model else ""), fontsize=9, loc="left")

    a = ax[5, 0]
    if st is not None:
        if st.has("energy"):
            a.plot(st.t, st.num("energy"), color=CHANNEL, lw=1.2, label="E_ch (in − out)")
        if st.has("generated"):
            a.plot(st.t, st.num("generated"), color=GEN, lw=1.2, label="generated")
    a.axhline(0.0, color=REF, lw=0.6, ls=":")
    a.set_ylabel("energy (J)")
    a.set_title("channel energy (passive iff E_ch ≥ 0)", fontsize=9, loc="left")
    a.set_xlabel("rig time t (s)")
    for a in ax[:, 0]:
        if a.get_legend_handles_labels()[0]:
            _legend(a)
        else:
            a.text(0.5, 0.5, "no data in this log", transform=a.transAxes, ha="center", va="center", color=REF)
    return fig


# ---------------------------------------------------------------- teleop figures: the paper's


def _title(s: Scenario, fig_name: str) -> str:
    return f"{fig_name}: {s.title}" if s.title else fig_name


def fig_pulse(res: SimResult, name: str = "sim1") -> Figure:
    """Fig. sim1: the force pulse the operator applies to the master, and what reaches the environment."""
    s = res.scenario
    fig, ax = _figure(2, row_in=2.2, title=f"{name}: a pulse of force on the master for a limited time")
    a = ax[0, 0]
    a.plot(res.t, res.f_h[:, 0], color=MASTER, lw=1.5, label="F_h (operator → master)")
    a.set_ylabel("force (N)")
    o = s.operator
    a.set_title(
        f"operator: {o.kind}, amplitude {o.amplitude[0]:g} N, from {o.start_s:g} s for {o.width_s:g} s",
        fontsize=9,
        loc="left",
    )
    a = ax[1, 0]
    a.plot(res.t, res.f_e[:, 0], color=SLAVE, lw=1.3, label="F_e (slave → environment)")
    e = s.environment
    a.set_title(
        f"environment: mass {e.mass:g} kg, damping {e.damping:g} N·s/m, stiffness {e.stiffness:g} N/m",
        fontsize=9,
        loc="left",
    )
    a.set_ylabel("force (N)")
    a.set_xlabel("t (s)")
    _shade(ax[:, 0], loss_windows(s))
    for a in ax[:, 0]:
        a.axhline(0.0, color=REF, lw=0.6, ls=":")
        _legend(a)
    return fig


def fig_pulse_response(res: SimResult, name: str = "sim2") -> Figure:
    """Fig. sim2: every signal returns to zero after the pulse (positions, velocities, waves,
    forces, and the energy stored in the robots); E_ch settles at what the loss absorbed."""
    s = res.scenario
    unit = _q_unit(s)
    fig, ax = _figure(
        5,
        row_in=1.8,
        title=f"{name}: position tracking and every signal damping out after the pulse"
        f"\n({_loss_text(s)}, λ = {s.control.lam:g}, b = {s.control.b:g})",
    )
    t = res.t
    rows: list[tuple[str, list[tuple[F64, str, str, str]]]] = [
        (f"position ({unit})", [(res.q_m[:, 0], "q_m", MASTER, "-"), (res.q_s[:, 0], "q_s", SLAVE, "--")]),
        (f"velocity ({unit}/s)", [(res.qd_m[:, 0], "q̇_m", MASTER, "-"), (res.qd_s[:, 0], "q̇_s", SLAVE, "--")]),
        (
            f"wave ({WAVE_UNIT})",
            [
                (res.u_m[:, 0], "u_m", MASTER, "-"),
                (res.u_s[:, 0], "u_s", "tab:cyan", ":"),
                (res.v_s[:, 0], "v_s", SLAVE, "-"),
                (res.v_m[:, 0], "v_m", "tab:brown", ":"),
            ],
        ),
        (
            "force (N)",
            [
                (res.f_h[:, 0], "F_h", MASTER, "-"),
                (res.f_e[:, 0], "F_e", SLAVE, "-"),
                (res.tau_m[:, 0], "τ_m", "tab:purple", "--"),
                (res.tau_s[:, 0], "τ_s", "tab:olive", "--"),
            ],
        ),
        (
            "energy (J)",
            [
                (res.stored_m + res.stored_s, "stored ½rᵀMr (master + slave)", "k", "-"),
                (res.energy, "E_ch (absorbed by the channel)", CHANNEL, "-"),
            ],
        ),
    ]
    for a, (ylabel, lines) in zip(ax[:, 0], rows, strict=True):
        for y, label, color, ls in lines:
            a.plot(t, y, color=color, ls=ls, lw=1.2, label=label)
        a.axhline(0.0, color=REF, lw=0.6, ls=":")
        a.set_ylabel(ylabel)
    _shade(ax[:, 0], loss_windows(s))
    for a in ax[:, 0]:
        _legend(a)
    ax[-1, 0].set_xlabel("t (s)")
    return fig


def fig_tracking(res: SimResult, name: str, ref: SimResult | None = None) -> Figure:
    """Figs. sim3–sim5: position tracking from unequal initial positions; with ``ref`` (the same run
    without loss) also the error's difference from it, which is the loss's own effect."""
    s = res.scenario
    unit = _q_unit(s)
    rows = 3 if ref is not None else 2
    fig, ax = _figure(
        rows, row_in=2.0, title=f"{name}: position tracking with different initial conditions, {_loss_text(s)}"
    )
    t = res.t
    a = ax[0, 0]
    a.plot(t, res.q_m[:, 0], color=MASTER, lw=1.3, label="q_m (master)")
    a.plot(t, res.q_s[:, 0], color=SLAVE, lw=1.3, ls="--", label="q_s (slave)")
    a.set_ylabel(f"position ({unit})")
    a.set_title(
        f"q_m(0) = {s.master.q0[0]:g} {unit}, q_s(0) = {s.slave.q0[0]:g} {unit}; {_operator_words(s)}",
        fontsize=9,
        loc="left",
    )
    e = res.q_m[:, 0] - res.q_s[:, 0]
    a = ax[1, 0]
    if ref is not None:
        a.plot(ref.t, ref.q_m[:, 0] - ref.q_s[:, 0], color=REF, lw=2.2, label="no loss (α/T = 0)")
    a.plot(t, e, color="k", lw=1.0, label=f"α/T = {s.channel.loss.rate:g}" if ref is not None else "q_m − q_s")
    a.set_ylabel(f"q_m − q_s ({unit})")
    a.set_title("tracking error", fontsize=9, loc="left")
    if ref is not None:
        a = ax[2, 0]
        d = e - (ref.q_m[:, 0] - ref.q_s[:, 0])
        a.plot(t, d, color=GEN, lw=1.1, label=f"error(α/T = {s.channel.loss.rate:g}) − error(no loss)")
        a.set_ylabel(f"Δ error ({unit})")
        a.set_title(f"the loss's own effect (max |Δ| = {np.abs(d).max():.3g} {unit})", fontsize=9, loc="left")
    for a in ax[:, 0]:
        a.axhline(0.0, color=REF, lw=0.6, ls=":")
    _shade(ax[:, 0], loss_windows(s))
    for a in ax[:, 0]:
        _legend(a)
    ax[-1, 0].set_xlabel("t (s)")
    return fig


def fig_waves(res: SimResult, name: str, after: bool) -> Figure:
    """Figs. sim6 / sim7: the wave variables before (u_m, v_s) or after (u_s, v_m: what each robot
    used) the loss channel; a zoom on one window shows the cut."""
    s = res.scenario
    t = res.t
    ghosts: list[F64 | None]
    if after:
        pairs = [
            (res.u_s[:, 0], "u_s = L·u_m (reaches the slave)", SLAVE),
            (res.v_m[:, 0], "v_m = L·v_s (reaches the master)", MASTER),
        ]
        ghosts = [res.u_m[:, 0], res.v_s[:, 0]]
        what = "after"
    else:
        pairs = [(res.u_m[:, 0], "u_m (master → channel)", MASTER), (res.v_s[:, 0], "v_s (slave → channel)", SLAVE)]
        ghosts = [None, None]
        what = "before"
    windows = loss_windows(s)
    fig = Figure(figsize=(10.0, 5.6), layout="constrained")
    FigureCanvasAgg(fig)
    fig.suptitle(f"{name}: wave variables {what} the data-loss channel ({_loss_text(s)})", fontsize=11)
    gs = fig.add_gridspec(2, 3)
    zoom = _zoom_window(windows, s.run.duration_s)
    for i, (y, label, color) in enumerate(pairs):
        a = fig.add_subplot(gs[i, :2])
        z = fig.add_subplot(gs[i, 2])
        for ax_ in (a, z):
            ax_.grid(True, lw=0.4, alpha=0.5)
            ghost = ghosts[i]
            if ghost is not None:
                ax_.plot(t, ghost, color=REF, lw=2.0, label="before the channel")
            ax_.plot(t, y, color=color, lw=1.1, label=label)
            ax_.axhline(0.0, color=REF, lw=0.6, ls=":")
        _shade([a], windows)
        _shade([z], windows, label_first=False)
        a.set_ylabel(f"wave ({WAVE_UNIT})")
        _legend(a)
        if zoom is not None:
            z.set_xlim(*zoom)
            sel = (t >= zoom[0]) & (t <= zoom[1])
            lo, hi = float(np.min(y[sel], initial=0.0)), float(np.max(y[sel], initial=0.0))
            if ghosts[i] is not None:
                g = ghosts[i]
                assert g is not None
                lo, hi = min(lo, float(g[sel].min(initial=0.0))), max(hi, float(g[sel].max(initial=0.0)))
            pad = 0.1 * (hi - lo or 1.0)
            z.set_ylim(lo - pad, hi + pad)
            z.set_title(f"zoom: {zoom[0]:g}–{zoom[1]:g} s", fontsize=9, loc="left")
        if i == 1:
            a.set_xlabel("t (s)")
            z.set_xlabel("t (s)")
    return fig


def _zoom_window(windows: list[tuple[float, float]], duration_s: float) -> tuple[float, float] | None:
    """A span around the loss window nearest the middle of the run (the first one is the start-up)."""
    if not windows:
        return None
    mid = duration_s / 2
    a, b = min(windows, key=lambda w: abs(w[0] - mid))
    w = max(b - a, 0.05)
    return a - 3 * w, b + 5 * w


def fig_forms(results: dict[str, SimResult], name: str = "forms") -> Figure:
    """The figure the paper lacks: the four L(t) forms side by side — L over one period, the
    channel's ledger E_ch, the energy the loss stage generated (|L| > 1), and the tracking error."""
    forms = list(results)
    fig, ax = _figure(4, len(forms), width_in=3.3 * len(forms), row_in=2.1, sharex="row")
    # Rows share their y scale so the forms compare at a glance, except E_ch: it differs by orders of
    # magnitude between forms (the titles give the numbers).
    for row in (0, 2, 3):
        for j in range(1, len(forms)):
            ax[row, j].sharey(ax[row, 0])
    any_s = next(iter(results.values())).scenario
    c = any_s.channel.loss
    fig.suptitle(
        f"{name}: the four L(t) forms, α/T = {c.rate:g}, T = {c.period_s:g} s, N = {c.terms} "
        f"(same run otherwise: {_scenario_words(any_s)})",
        fontsize=11,
    )
    tt = np.linspace(0.0, c.period_s, 4001)
    for j, form in enumerate(forms):
        res = results[form]
        lc = res.scenario.channel.loss
        L = loss_form(lc.model, tt, lc.period_s, lc.rate, lc.terms, lc.phase_s)
        a = ax[0, j]
        a.plot(tt, loss_form("pulse", tt, lc.period_s, lc.rate), color=REF, lw=2.0, label="pulse (exact)")
        a.plot(tt, L, color="k", lw=1.0, label="this form")
        a.axhline(1.0, color=GEN, lw=0.7, ls=":")
        a.set_title(f"{form}: L ∈ [{L.min():.2f}, {L.max():.2f}], mean {L.mean():.2f}", fontsize=9, loc="left")
        a.set_xlabel("τ = t mod T (s)")
        a = ax[1, j]
        a.plot(res.t, res.energy, color=CHANNEL, lw=1.2, label="E_ch")
        a.set_title(f"E_ch: min {res.energy.min():.2g} J, final {res.energy[-1]:.3g} J", fontsize=9, loc="left")
        a = ax[2, j]
        a.plot(res.t, res.generated, color=GEN, lw=1.2, label="generated")
        ticks_gen = int(np.count_nonzero(np.abs(res.to_slave.factor) > 1.0))
        a.set_title(
            f"generated: {res.generated[-1]:.3g} J (|L| > 1 on {100 * ticks_gen / len(res.t):.0f} % of packets)",
            fontsize=9,
            loc="left",
        )
        a = ax[3, j]
        err = np.abs(res.q_m[:, 0] - res.q_s[:, 0])
        a.plot(res.t, err, color="k", lw=1.0, label="|q_m − q_s|")
        a.set_title(
            f"tracking error: rms {np.sqrt(np.mean(err**2)):.3g} {_q_unit(res.scenario)}", fontsize=9, loc="left"
        )
        a.set_xlabel("t (s)")
        _shade(ax[1:, j], loss_windows(res.scenario), label_first=False)
        for a in ax[:, j]:
            a.axhline(0.0, color=REF, lw=0.6, ls=":")
    ax[0, 0].set_ylabel("L (–)")
    ax[1, 0].set_ylabel("E_ch (J)")
    ax[2, 0].set_ylabel("generated (J)")
    ax[3, 0].set_ylabel(f"|q_m − q_s| ({_q_unit(any_s)})")
    _legend(ax[0, 0], inside="lower right")
    return fig


def _operator_words(s: Scenario) -> str:
    o = s.operator
    a = o.amplitude[0]
    if o.kind == "none":
        return "no operator force"
    if o.kind == "sine":
        return f"operator F_h = {a:g} N·sin(2π·{o.frequency_hz:g} Hz·t)"
    if o.kind == "pulse":
        return f"operator pulse {a:g} N from {o.start_s:g} s for {o.width_s:g} s"
    return f"operator {o.kind}"


def _scenario_words(s: Scenario) -> str:
    return f"{_operator_words(s)}, q_s(0) = {s.slave.q0[0]:g}, {s.environment.kind} environment"
