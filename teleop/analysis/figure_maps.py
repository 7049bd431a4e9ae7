"""The maps of ``teleop figures`` (``maps_forms``, ``maps_loss``): tracking error and the minimum of
the channel energy E_ch over two channel parameters, one heat map per loss model, with the
passivity boundary. Run with the sweep's runner (:func:`teleop.analysis.sweep.run_local`: every point
validated, then simulated in chunks on the local cores); docs/figures.md gives the grids and what
the maps show.

A map's x axis is the fraction of time or packets lost — α/T for the periodic forms, the loss
probability p for Bernoulli, the stationary bad-state share π = p_gb / (p_gb + p_bg) for
Gilbert–Elliott (p_bg fixed, loss_bad = 1, loss_good = 0) — so the panels of one figure share it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["MAPS", "QUICK_SETS", "MapSpec", "Panel", "draw_map", "fig_map", "map_rows", "summary"]

Sets = Callable[[float, float], list[str]]


@dataclass(frozen=True)
class Panel:
    label: str  # the loss model, as the panel's title
    sets: Sets  # (x, y) → the --set overrides of that cell


@dataclass(frozen=True)
class MapSpec:
    """One figure: a scenario, the cell grid (x and y levels, full and ``--quick``), and the panels."""

    name: str
    scenario: str  # a shipped scenario (teleop/scenarios)
    base: tuple[str, ...]  # overrides of every point (duration, ...)
    x_label: str
    x: tuple[float, ...]
    y_label: str
    y: tuple[float, ...]
    panels: tuple[Panel, ...]
    metrics: tuple[str, ...] = ("rms_error", "energy_min")  # one row of heat maps each
    quick_x: tuple[float, ...] = ()
    quick_y: tuple[float, ...] = ()


GE_P_BG = 0.2  # Gilbert–Elliott: bad → good per packet (a mean burst of 5 packets, 5 ms at 1 kHz)


def _periodic(form: str) -> Sets:
    """α/T = x, T = y, the first window at T/2 (the robots are moving when it comes: a window at t = 0
    would absorb the start's transient first and hide what the form generates before it)."""
    return lambda x, y: [
        f"channel.loss.model={form}",
        f"channel.loss.rate={x!r}",
        f"channel.loss.period_s={y!r}",
        f"channel.loss.phase_s={y / 2!r}",
    ]


def _bernoulli(x: float, y: float) -> list[str]:
    return ["channel.loss.model=bernoulli", f"channel.loss.p={x!r}", f"channel.delay_s={y!r}"]


def ge_p_gb(share: float, p_bg: float = GE_P_BG) -> float:
    """p_gb for a stationary bad-state share π = p_gb / (p_gb + p_bg)."""
    return share * p_bg / (1.0 - share)


def _gilbert_elliott(x: float, y: float) -> list[str]:
    return [
        "channel.loss.model=gilbert-elliott",
        f"channel.loss.p_gb={ge_p_gb(x)!r}",
        f"channel.loss.p_bg={GE_P_BG!r}",
        "channel.loss.loss_good=0.0",
        "channel.loss.loss_bad=1.0",
        f"channel.delay_s={y!r}",
    ]


MAPS: dict[str, MapSpec] = {
    "maps_forms": MapSpec(
        name="maps_forms",
        scenario="forms_pulse",
        base=("run.duration_s=20.0",),
        x_label="α/T",
        x=(0.01, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4),
        y_label="T (s)",
        y=(0.5, 1.0, 2.0, 5.0, 10.0, 20.0),
        panels=tuple(Panel(f, _periodic(f)) for f in ("pulse", "fejer", "fourier")),
        metrics=("rms_error", "energy_min", "generated"),
        quick_x=(0.05, 0.3),
        quick_y=(1.0, 5.0),
    ),
    "maps_loss": MapSpec(
        name="maps_loss",
        scenario="forms_pulse",
        base=("run.duration_s=20.0",),
        x_label="fraction lost (p; π = p_gb/(p_gb + p_bg))",
        x=(0.0, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4),
        y_label="delay (s)",
        y=(0.0, 0.01, 0.02, 0.05, 0.1, 0.2),
        panels=(Panel("bernoulli", _bernoulli), Panel("gilbert-elliott", _gilbert_elliott)),
        quick_x=(0.0, 0.3),
        quick_y=(0.0, 0.1),
    ),
}
QUICK_SETS = ("run.duration_s=12.0", "run.rate_hz=250")  # teleop figures --quick


def map_rows(
    spec: MapSpec,
    x: Sequence[float] | None = None,
    y: Sequence[float] | None = None,
    base: Sequence[str] | None = None,
    jobs: int = 1,
) -> dict[str, list[dict[str, Any]]]:
    """Simulate every cell of every panel (the sweep's runner, ``jobs`` local processes); the rows of
    each panel (:func:`teleop.analysis.sweep.point_metrics`, plus ``x`` and ``y``), in cell order."""
    from teleop.analysis.sweep import (
        Point,
        StopRequest,
        SweepSpec,
        chunk_points,
        run_local,
        validate_points,
    )
    from teleop.scenarios import path as scenario_path
    from teleop.shared.core.config import load_raw

    xs, ys = tuple(spec.x if x is None else x), tuple(spec.y if y is None else y)
    sets = tuple(spec.base if base is None else base)
    path = scenario_path(spec.scenario)
    sweep = SweepSpec(scenario=spec.scenario, raw=load_raw(path), base_dir=str(path.resolve().parent))
    cells = [(p.label, xv, yv) for p in spec.panels for xv in xs for yv in ys]
    by_label = {p.label: p for p in spec.panels}
    points = [
        Point(index=i, values={}, overrides=(*sets, *by_label[label].sets(xv, yv)))
        for i, (label, xv, yv) in enumerate(cells)
    ]
    cost = validate_points(sweep, points)
    rows: list[dict[str, Any]] = []
    run_local(sweep, chunk_points(points, cost, jobs), jobs, rows.extend, StopRequest())
    out: dict[str, list[dict[str, Any]]] = {p.label: [] for p in spec.panels}
    for row in sorted(rows, key=lambda r: r["point"]):
        label, xv, yv = cells[row["point"]]
        out[label].append(row | {"x": xv, "y": yv})
    return out


def fig_map(spec: MapSpec, rows: dict[str, list[dict[str, Any]]], title: str) -> Figure:
    """One column per panel (loss model), one row per metric of ``spec``, one colour scale per
    row; the passivity boundary (black; dashed where packets start to generate energy), non-passive
    cells circled (teleop sweep's heat maps, :mod:`teleop.analysis.sweep_plot`)."""
    from teleop.analysis.plotting import _figure
    from teleop.analysis.sweep_plot import LEGEND, _heat, _label, grid_cells

    labels = [p.label for p in spec.panels]
    any_rows = next(r for r in rows.values() if r)
    xs = sorted({r["x"] for r in any_rows})
    ys = sorted({r["y"] for r in any_rows})
    n = len(labels)
    fig, axes = _figure(
        len(spec.metrics), n, width_in=3.9 * n + 0.6, row_in=3.1, sharex=False, title=f"{title}\n{LEGEND}"
    )
    for i, metric in enumerate(spec.metrics):
        cells = {}
        for lb in labels:
            cols = {k: [r[k] for r in rows[lb]] for k in rows[lb][0]}
            cols["strictly_passive"] = [v == "passive" for v in cols["verdict"]]
            value, passive, diverged = grid_cells(cols, ["x", "y"], [xs, ys], metric)
            strict = grid_cells(cols, ["x", "y"], [xs, ys], metric, "strictly_passive")[1]
            cells[lb] = (value, passive, diverged, strict)
        finite = np.concatenate([c[0][np.isfinite(c[0])] for c in cells.values()])
        vlim = (float(finite.min()), float(finite.max())) if finite.size else None
        for j, lb in enumerate(labels):
            value, passive, diverged, strict = cells[lb]
            ax = axes[i, j]
            _heat(fig, ax, value, passive, diverged, metric, xs, ys, spec.x_label, spec.y_label, vlim,
                  colorbar=j == n - 1, strict=strict)  # fmt: skip
            ax.set_title(f"{lb}: {_label(metric)}", fontsize=9)
    return fig


def summary(rows: dict[str, list[dict[str, Any]]]) -> dict[str, dict[str, float]]:
    """Per panel: the range of the tracking error, the lowest E_ch, the most energy generated and the
    share of cells whose channel stayed passive (what docs/figures.md quotes)."""
    out = {}
    for lb, rs in rows.items():
        err = [r["rms_error"] for r in rs if math.isfinite(r["rms_error"])]
        out[lb] = {
            "rms_error_min": min(err) if err else math.nan,
            "rms_error_max": max(err) if err else math.nan,
            "energy_min": min(r["energy_min"] for r in rs),
            "generated_max": max(r["generated"] for r in rs),
            "passive_share": sum(bool(r["passive"]) for r in rs) / len(rs),
        }
    return out


def draw_map(name: str, quick: bool = False, jobs: int | None = None) -> Figure:
    """The figure ``name`` of :data:`MAPS`: the full grid on ``jobs`` local processes (default: the
    cores this process may use), or with ``quick`` two levels per axis of 12 s runs at 250 Hz in
    this process."""
    import os

    spec = MAPS[name]
    if quick:
        rows = map_rows(spec, spec.quick_x, spec.quick_y, QUICK_SETS, jobs=1)
    else:
        rows = map_rows(spec, jobs=jobs or len(os.sched_getaffinity(0)))
    n = len(spec.x if not quick else spec.quick_x) * len(spec.y if not quick else spec.quick_y)
    what = ", ".join(p.label for p in spec.panels)
    return fig_map(spec, rows, f"{name}: {spec.scenario}, {n} runs per panel ({what})")
