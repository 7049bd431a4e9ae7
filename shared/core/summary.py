"""The run summary, computed the same way from a simulation's arrays or from any log of the contract."""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from teleop.shared.core.sim import SimResult

__all__ = ["Summary", "summarize", "summarize_sim"]


@dataclass(frozen=True)
class Summary:
    duration_s: float
    ticks: int
    rms_error: float  # RMS over time of |q_m − q_s|
    max_error: float
    final_error: float
    energy_min: float  # minimum of the channel ledger E_ch
    energy_final: float
    generated: float
    delivered: int
    dropped: int
    drop_fraction: float
    lost: int  # dropped + delivered with L = 0 (``scale`` mode's loss shows here, not in ``dropped``); -1: unknown
    lost_fraction: float
    diverged_t: float = -1.0  # first rig time at which q_m or q_s is not finite; -1: never

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def lines(self) -> list[str]:
        return [
            f"duration        {self.duration_s:.3f} s ({self.ticks} ticks)",
            f"tracking error  rms {self.rms_error:.4g}  max {self.max_error:.4g}  final {self.final_error:.4g}",
            f"channel energy  min {self.energy_min:.4g}  final {self.energy_final:.4g}  ({self.verdict()})",
            f"generated       {self.generated:.4g}",
            f"packets         delivered {self.delivered}  dropped {self.dropped}  "
            f"({100 * self.drop_fraction:.2f} % dropped)  "
            + (
                f"lost {self.lost} ({100 * self.lost_fraction:.2f} %: dropped or L = 0)"
                if self.lost >= 0
                else "lost n/a (the log predates the count)"
            ),
        ]

    def verdict(self) -> str:
        if self.diverged_t >= 0:
            return f"DIVERGED: the state is out of bounds or not finite from t = {self.diverged_t:.4g} s"
        if not np.isfinite(self.energy_min):
            return "channel energy unknown (no finite E_ch in the log)"
        if self.energy_min < -1e-12:
            return "ACTIVE: the channel gave out more energy than it took in"
        if self.generated > 1e-12:  # |L| > 1 at some packets (the Fourier forms' overshoot)
            return f"net passive: E_ch ≥ 0 throughout, but packets with |L| > 1 generated {self.generated:.3g} J"
        return "passive"


def summarize(
    t: NDArray[np.float64],
    q_m: NDArray[np.float64],
    q_s: NDArray[np.float64],
    energy: NDArray[np.float64],
    generated: float,
    delivered: int,
    dropped: int,
    lost: int,
) -> Summary:
    """Tracking error is the joint-space distance |q_m − q_s| at each tick. A run whose state stopped
    being finite (a numerically unstable setting) says when, instead of a verdict on its energy."""
    with np.errstate(over="ignore", invalid="ignore"):
        err = np.linalg.norm(np.atleast_2d(q_m) - np.atleast_2d(q_s), axis=-1) if len(t) else np.zeros(0)
        rms = float(np.sqrt(np.mean(err**2))) if err.size else float("nan")
    bad = ~np.isfinite(err)
    diverged_t = float(t[int(np.argmax(bad))]) if bad.any() else -1.0
    total = delivered + dropped
    return Summary(
        duration_s=float(t[-1] - t[0]) if len(t) else 0.0,
        ticks=len(t),
        rms_error=rms,
        max_error=float(err.max()) if err.size else float("nan"),
        final_error=float(err[-1]) if err.size else float("nan"),
        energy_min=float(energy.min()) if energy.size else float("nan"),
        energy_final=float(energy[-1]) if energy.size else float("nan"),
        generated=float(generated),
        delivered=int(delivered),
        dropped=int(dropped),
        drop_fraction=dropped / total if total else 0.0,
        lost=int(lost),
        lost_fraction=(lost / total if total else 0.0) if lost >= 0 else float("nan"),
        diverged_t=diverged_t,
    )


def summarize_sim(res: SimResult) -> Summary:
    """:func:`summarize` of a simulation's arrays (the counters at the last tick); a run also diverged
    where either site's state first left ``live.q_max`` / ``live.qd_max`` (the live sites' rule)."""
    summ = summarize(
        res.t,
        res.q_m,
        res.q_s,
        res.energy,
        float(res.generated[-1]),
        int(res.delivered[-1]),
        int(res.dropped[-1]),
        int(res.lost[-1]),
    )
    live = res.scenario.live
    with np.errstate(invalid="ignore"):
        out = np.zeros(len(res.t), dtype=bool)
        for q, qd in ((res.q_m, res.qd_m), (res.q_s, res.qd_s)):
            out |= ~(np.abs(q) <= live.q_max).all(axis=-1) | ~(np.abs(qd) <= live.qd_max).all(axis=-1)
    if out.any():
        t_out = float(res.t[int(np.argmax(out))])
        if summ.diverged_t < 0 or t_out < summ.diverged_t:
            summ = replace(summ, diverged_t=t_out)
    return summ
