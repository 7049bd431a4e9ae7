"""``teleop figures --out DIR``: the paper's seven simulation figures, and three it lacks (the L(t)
forms compared, and maps of tracking and channel energy over the loss parameters), as PNGs.

Each figure is drawn from scenario files shipped in ``teleop/scenarios/`` and simulated in-process
(:func:`teleop.shared.core.sim.simulate`; the maps with the sweep's runner on the local cores,
:mod:`teleop.analysis.figure_maps`); docs/figures.md explains what each shows and which of the paper's open
parameters (λ, environment, operator force) the files choose.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from teleop.shared.core.errors import UserError, check_writable

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from teleop.shared.core.config import Scenario
    from teleop.shared.core.sim import SimResult

__all__ = ["FIGURES", "FigureSpec", "make_figures"]

FORMS = ("pulse", "paper", "fourier", "fejer")


@dataclass(frozen=True)
class FigureSpec:
    name: str  # file stem and the paper's label
    scenarios: tuple[str, ...]  # shipped scenario names it is drawn from
    caption: str  # the paper's caption (or ours, for the extra figure)
    draw: Callable[[Callable[[str], SimResult], str], Figure]


def _sim1(run: Callable[[str], SimResult], name: str) -> Figure:
    from teleop.analysis.plotting import fig_pulse

    return fig_pulse(run("sim_pulse"), name)


def _sim2(run: Callable[[str], SimResult], name: str) -> Figure:
    from teleop.analysis.plotting import fig_pulse_response

    return fig_pulse_response(run("sim_pulse"), name)


def _tracking(scenario: str, with_ref: bool) -> Callable[[Callable[[str], SimResult], str], Figure]:
    def draw(run: Callable[[str], SimResult], name: str) -> Figure:
        from teleop.analysis.plotting import fig_tracking

        res = run(scenario)
        return fig_tracking(res, name, ref=run(f"{scenario}@noloss") if with_ref else None)

    return draw


def _waves(after: bool) -> Callable[[Callable[[str], SimResult], str], Figure]:
    def draw(run: Callable[[str], SimResult], name: str) -> Figure:
        from teleop.analysis.plotting import fig_waves

        return fig_waves(run("sim_waves"), name, after=after)

    return draw


def _forms(run: Callable[[str], SimResult], name: str) -> Figure:
    from teleop.analysis.plotting import fig_forms

    return fig_forms({f: run(f"forms_{f}") for f in FORMS}, name)


def _map(run: Callable[[str], SimResult], name: str) -> Figure:
    """A map of teleop/analysis/figure_maps.py: its own grid of runs, with the sweep's runner."""
    from teleop.analysis.figure_maps import draw_map

    return draw_map(name, quick=getattr(run, "quick", False))


FIGURES: tuple[FigureSpec, ...] = (
    FigureSpec("sim1", ("sim_pulse",), "apply a pulse to the master in a limited time", _sim1),
    FigureSpec(
        "sim2",
        ("sim_pulse",),
        "position tracking and damping all signal after applying a pulse in a limited time",
        _sim2,
    ),
    FigureSpec(
        "sim3",
        ("sim_offset",),
        "position tracking with different initial conditions and α/T = 0",
        _tracking("sim_offset", with_ref=False),
    ),
    FigureSpec(
        "sim4",
        ("sim_loss2",),
        "position tracking with different initial conditions and α/T = 0.02",
        _tracking("sim_loss2", with_ref=True),
    ),
    FigureSpec(
        "sim5",
        ("sim_loss5",),
        "position tracking with different initial conditions and α/T = 0.05",
        _tracking("sim_loss5", with_ref=True),
    ),
    FigureSpec("sim6", ("sim_waves",), "wave variable signal before data loss channel", _waves(after=False)),
    FigureSpec("sim7", ("sim_waves",), "wave variable signal after data loss channel", _waves(after=True)),
    FigureSpec(
        "forms",
        tuple(f"forms_{f}" for f in FORMS),
        "E_ch and generated for the four L(t) forms (not in the paper)",
        _forms,
    ),
    FigureSpec(
        "maps_forms",
        ("forms_pulse",),
        "tracking error, min E_ch and generated over (α/T, T) for pulse, fejer, fourier (not in the paper)",
        _map,
    ),
    FigureSpec(
        "maps_loss",
        ("forms_pulse",),
        "tracking error and min E_ch over (fraction lost, delay), Bernoulli and Gilbert–Elliott (not in the paper)",
        _map,
    ),
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, metavar="DIR", help="directory for the PNGs (created if needed)")
    p.add_argument(
        "--only",
        metavar="NAMES",
        help="comma-separated subset, e.g. sim4,forms (default: all of " + ", ".join(f.name for f in FIGURES) + ")",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="short runs (12 s at 250 Hz; maps on 2 × 2 grids) for a smoke test; the figures are then not the paper's",
    )
    from teleop.cli.rig_args import number

    p.add_argument("--dpi", type=number(10, 1200, integer=True), default=110, help="PNG resolution (default 110)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr (shown only on a terminal)")


def _normal(s: Scenario) -> Scenario:
    """The scenario without its prose, so runs that differ only in title share one simulation."""
    return replace(s, title="", description="")


class _Runner:
    """Loads shipped scenarios and simulates each distinct one once. ``NAME@noloss`` is NAME with
    its loss rate set to 0: the reference run of the tracking figures."""

    def __init__(self, quick: bool) -> None:
        self.quick = quick
        self._cache: dict[Scenario, SimResult] = {}
        self.sim_s = 0.0

    def scenario(self, key: str) -> Scenario:
        from teleop.scenarios import DIR
        from teleop.shared.core.config import load_scenario, with_loss

        name, _, variant = key.partition("@")
        path = DIR / f"{name}.toml"
        if not path.is_file():
            raise UserError(f"shipped scenario {name!r} is missing ({path})")
        sets = ["run.duration_s=12.0", "run.rate_hz=250"] if self.quick else []
        s = load_scenario(path, sets)
        if variant == "noloss":
            s = with_loss(s, replace(s.channel.loss, rate=0.0))
        return s

    def __call__(self, key: str) -> SimResult:
        from teleop.shared.core.sim import simulate

        s = self.scenario(key)
        k = _normal(s)
        if k not in self._cache:
            t0 = time.perf_counter()
            self._cache[k] = simulate(s)
            self.sim_s += time.perf_counter() - t0
        res = self._cache[k]
        return res if res.scenario == s else replace(res, scenario=s)


def make_figures(
    out: str | Path,
    only: list[str] | None = None,
    quick: bool = False,
    dpi: int = 110,
    echo: Callable[[str], None] | None = None,
    progress: Callable[[int, int, str], None] | None = None,
) -> list[Path]:
    """Simulate and draw the figures; returns the PNG paths in the order of :data:`FIGURES`.
    ``progress(done, total, name)``: called before each figure (and at the end, name '')."""
    from teleop.analysis.plotting import save

    names = [f.name for f in FIGURES]
    wanted = only or names
    unknown = [n for n in wanted if n not in names]
    if unknown:
        raise UserError(f"--only: unknown figure {', '.join(unknown)} (figures: {', '.join(names)})")
    out_dir = Path(out)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"--out {out_dir}: cannot create: {e.strerror or e}") from None
    for name in wanted:  # every output checked before the first (long) simulation
        check_writable(out_dir / f"{name}.png", "--out")
    run = _Runner(quick)
    paths: list[Path] = []
    for spec in FIGURES:
        if spec.name not in wanted:
            continue
        if progress is not None:
            progress(len(paths), len(wanted), spec.name)
        fig = spec.draw(run, spec.name)
        p = save(fig, out_dir / f"{spec.name}.png", dpi=dpi)
        paths.append(p)
        if echo:
            echo(f"{p}  ({', '.join(spec.scenarios)}: {spec.caption})")
    if progress is not None:
        progress(len(paths), len(wanted), "")
    return paths


def run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    only = [n.strip() for n in args.only.split(",") if n.strip()] if args.only is not None else None
    if only == []:
        raise UserError(f"--only {args.only!r}: names no figure")
    from teleop.cli.progress import Progress

    with Progress(args.quiet) as prog:
        bar = prog.task("figures", None)
        paths = make_figures(
            args.out,
            only,
            quick=args.quick,
            dpi=args.dpi,
            echo=print,
            progress=lambda done, total, name: bar.update(done, f"figure {name}" if name else "figures", total),
        )
    print(f"{len(paths)} figure{'' if len(paths) == 1 else 's'} in {args.out}  ({time.perf_counter() - t0:.1f} s)")
    return 0
