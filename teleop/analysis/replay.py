"""``teleop replay``: a recorded run (live or simulated) re-run in the simulator with the operator
force it actually applied, under the same or a changed channel, and compared with the recording.

The master's ``master/state`` carries ``f_ext``, the F_h it applied at each tick (scripted force,
dashboard pulses and the hand, saturated: master_site/operator.py), and ``seq``, the tick. The replay
hands that force to :func:`teleop.shared.core.sim.simulate` as an array of one row per tick (``operator_force``),
so the scenario's own ``[operator]`` is not used. In memory rather than as a trace file: a tick's
force is used exactly as recorded (a trace is interpolated between rows and bounded to 10⁶ rows,
17 min at 1 kHz), nothing is written to disk, and no float is formatted.

Everything here but :func:`recording` (which reads the loaded log's columns) is pure.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from teleop.shared.core.errors import UserError

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from teleop.shared.core.config import Scenario
    from teleop.shared.core.sim import SimResult
    from teleop.shared.core.summary import Summary
    from teleop.shared.log.logdata import LogData

__all__ = [
    "FIXED_KEYS",
    "METRIC_ROWS",
    "Recording",
    "agreement",
    "check_sets",
    "fig_replay",
    "metrics",
    "per_tick_force",
    "recording",
    "replay_scenario",
]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

# ``--set`` keys a replay cannot change: the force is the recorded one, the ticks the recorded ones.
FIXED_KEYS = ("operator.", "run.rate_hz", "run.duration_s")

# The side-by-side table: metric → (label, format).
METRIC_ROWS: dict[str, tuple[str, str]] = {
    "rms_error": ("tracking error rms", ".4g"),
    "max_error": ("tracking error max", ".4g"),
    "final_error": ("tracking error final", ".4g"),
    "settled_rms_error": ("error rms after F_h ends + 5 s", ".4g"),
    "energy_min": ("E_ch min (J)", ".4g"),
    "energy_final": ("E_ch final (J)", ".4g"),
    "generated": ("generated (J)", ".4g"),
    "lost_fraction": ("packets lost", ".2%"),
    "verdict": ("verdict", ""),
}
_VERDICTS = {"passive": "passive", "net": "net-passive", "ACTIVE:": "active", "DIVERGED:": "diverged"}
SETTLE_AFTER_S = 5.0  # as teleop sweep's default --settle-after


@dataclass(frozen=True)
class Recording:
    """What a replay needs from a log, per tick of the recorded run (index = seq = tick)."""

    rig: str
    n_ticks: int  # last master tick in the log + 1
    f_h: F64  # (n_ticks, m): the applied F_h; a tick without a master state holds the tick before's
    master: tuple[I64, F64, I64]  # (seq, q, rx_seq) of the master's states as recorded
    slave: tuple[I64, F64, I64]
    energy: tuple[F64, F64]  # (t, E_ch) of channel/stats (the relay's ledger; the simulator's in a sim log)
    summary: Summary  # teleop inspect's summary of the rig
    t: F64  # (t, q_m, q_s) aligned on the master's state times (teleop.shared.log.logdata.aligned_positions)
    q_m: F64
    q_s: F64
    notes: list[str] = field(default_factory=list)


def check_sets(sets: Sequence[str]) -> None:
    """Refuse a ``--set`` the replay cannot honour (one line, exit 2)."""
    for s in sets:
        key = s.partition("=")[0].strip()
        if any(key == k or (k.endswith(".") and key.startswith(k)) for k in FIXED_KEYS):
            raise UserError(
                f"--set {s}: a replay keeps the recorded operator force and ticks; "
                "change the channel, the control or the robots (e.g. --set channel.delay_s=0.05)"
            )


def per_tick_force(seq: I64, f_ext: F64, n_ticks: int) -> F64:
    """F_h at every tick 0..n_ticks − 1 from the (seq, f_ext) samples of the master's states: each
    sample holds until the next (ticks the recorder lost, or ``live.state_hz`` below the rate), 0
    before the first; non-finite samples are skipped."""
    f = np.asarray(f_ext, dtype=np.float64).reshape(len(seq), -1)
    seq = np.asarray(seq, dtype=np.int64)
    ok = (seq >= 0) & (seq < n_ticks) & np.all(np.isfinite(f), axis=1)
    seq, f = seq[ok], f[ok]
    order = np.argsort(seq, kind="stable")
    seq, f = seq[order], f[order]
    out: F64 = np.zeros((n_ticks, f.shape[1]))
    if seq.size == 0:
        return out
    idx = np.searchsorted(seq, np.arange(n_ticks), side="right") - 1
    have = idx >= 0
    out[have] = f[idx[have]]
    return out


def _states(log_rig: Any, site: str) -> tuple[I64, F64, I64]:
    st = log_rig.get(f"{site}/state")
    if st is None or not st.has("seq") or not st.has("q"):
        raise UserError(f"the log has no {site}/state of rig {log_rig.name!r}: nothing to replay")
    seq = st.num("seq")
    q = st.vec("q")
    rx = st.num("rx_seq") if st.has("rx_seq") else np.full(len(seq), -1.0)
    ok = np.isfinite(seq) & np.all(np.isfinite(q), axis=1)
    return seq[ok].astype(np.int64), q[ok], np.nan_to_num(rx[ok], nan=-1.0).astype(np.int64)


def recording(log: LogData, rig: str | None = None) -> Recording:
    """The recorded run of one rig of a loaded log (the only one, or ``rig``)."""
    from teleop.analysis.inspect import rig_summary
    from teleop.shared.log.logdata import aligned_positions

    rigs = log.select_rigs(rig)
    if len(rigs) != 1:
        raise UserError(f"{log.path}: holds rigs {', '.join(r.name for r in rigs)}; choose one with --rig")
    r = rigs[0]
    ms = r.get("master/state")
    if ms is None or not ms.has("f_ext"):
        raise UserError(
            f"{log.path}: rig {r.name!r} has no master/state with f_ext (the applied F_h): nothing to replay"
        )
    master, slave = _states(r, "master"), _states(r, "slave")
    seq_all = ms.num("seq")
    fin = np.isfinite(seq_all)
    n_ticks = int(master[0].max()) + 1
    f_h = per_tick_force(seq_all[fin].astype(np.int64), ms.vec("f_ext")[fin], n_ticks)
    notes = []
    missing = n_ticks - np.unique(master[0]).size
    if missing:
        notes.append(f"{missing} of {n_ticks} ticks have no master state in the log: F_h held from the tick before")
    st = r.get("channel/stats")
    energy = (st.t, st.num("energy")) if st is not None and st.has("energy") else (np.zeros(0), np.zeros(0))
    notes += _event_notes(r)
    pos = aligned_positions(r)
    t, q_m, q_s = pos if pos is not None else (np.zeros(0), np.zeros((0, 1)), np.zeros((0, 1)))
    return Recording(
        rig=r.name, n_ticks=n_ticks, f_h=f_h, master=master, slave=slave, energy=energy,
        summary=rig_summary(r), t=t, q_m=q_m, q_s=q_s, notes=notes,
    )  # fmt: skip


def _event_notes(r: Any) -> list[str]:
    """What the replay cannot follow: the channel changed mid-run, a reset of both sites."""
    ev = r.get("events")
    if ev is None or not ev.has("event"):
        return []
    names = ev["event"]
    t = ev.t
    detail = ev["detail"] if ev.has("detail") else np.full(len(names), None, dtype=object)
    out = []
    changed = [i for i, n in enumerate(names) if n == "settings changed"]
    if changed:
        out.append(
            f"the channel's settings were changed {len(changed)} time(s) during the run (first at "
            f"t = {t[changed[0]]:.3f} s); the replay runs one channel throughout"
        )
    resets = [i for i, n in enumerate(names) if n == "operator" and isinstance(detail[i], dict)
              and detail[i].get("kind") == "reset"]  # fmt: skip
    if resets:
        out.append(
            f"the sites were reset {len(resets)} time(s) (first at t = {t[resets[0]]:.3f} s); the replay does not reset"
        )
    return out


def replay_scenario(base: Scenario, rec: Recording) -> Scenario:
    """``base`` over the recorded ticks: its duration set to cover them."""
    run = replace(base.run, duration_s=rec.n_ticks / base.run.rate_hz)
    assert run.n_ticks == rec.n_ticks
    return replace(base, run=run)


def check_rate(s: Scenario, log: LogData, rec: Recording) -> None:
    """The states' ``t`` must be their ``seq`` at the scenario's rate (a log of another rate, or the
    wrong ``--scenario``: one line)."""
    ms = log.rig(rec.rig).get("master/state")
    assert ms is not None
    seq, t = ms.num("seq"), ms.t
    ok = np.isfinite(seq) & np.isfinite(t)
    if ok.sum() >= 2:
        rate = float((seq[ok][-1] - seq[ok][0]) / (t[ok][-1] - t[ok][0])) if t[ok][-1] > t[ok][0] else math.nan
        if not math.isfinite(rate) or abs(rate - s.run.rate_hz) > 1e-6 * s.run.rate_hz:
            raise UserError(
                f"{log.path}: its ticks are at {rate:.6g} Hz, the scenario's run.rate_hz is {s.run.rate_hz:g}: "
                "not the scenario this log ran (give it with --scenario)"
            )
    if rec.f_h.shape[1] != len(s.operator.amplitude):
        raise UserError(
            f"{log.path}: F_h has {rec.f_h.shape[1]} components, the scenario's robots {len(s.operator.amplitude)}: "
            "not the scenario this log ran (give it with --scenario)"
        )


def simulate_replay(s: Scenario, rec: Recording, live_rules: bool) -> SimResult:
    """The replay: ``s`` over the recorded ticks, the master driven by the recorded F_h."""
    from teleop.shared.core.sim import simulate

    return simulate(replay_scenario(s, rec), live_rules=live_rules, operator_force=rec.f_h)


# ---------------------------------------------------------------- comparison (pure)


def _settled(t: F64, q_m: F64, q_s: F64, f_h_t: F64, f_h: F64) -> float:
    from teleop.analysis.sweep import input_end_s, tracking_error, window_error

    if len(t) == 0:
        return math.nan
    return window_error(t, tracking_error(q_m, q_s), input_end_s(f_h_t, f_h) + SETTLE_AFTER_S)[0]


def metrics(summ: Summary, t: F64, q_m: F64, q_s: F64, f_h_t: F64, f_h: F64) -> dict[str, Any]:
    """The table's column of one run: its summary (teleop sim's, or teleop inspect's for the log) and
    the RMS error from 5 s after the operator's force stops changing (teleop sweep's
    ``settled_rms_error``)."""
    verdict = summ.verdict()  # its class, as teleop sweep's verdict column
    return {
        "rms_error": summ.rms_error,
        "max_error": summ.max_error,
        "final_error": summ.final_error,
        "settled_rms_error": _settled(t, q_m, q_s, f_h_t, f_h),
        "energy_min": summ.energy_min,
        "energy_final": summ.energy_final,
        "generated": summ.generated,
        "lost_fraction": summ.lost_fraction,
        "verdict": _VERDICTS.get(verdict.split(" ", 1)[0], "unknown"),
    }


def sim_metrics(res: SimResult) -> dict[str, Any]:
    """:func:`metrics` of a replay (its summary is teleop sim's)."""
    from teleop.shared.core.summary import summarize_sim

    return metrics(summarize_sim(res), res.t, res.q_m, res.q_s, res.t, res.f_h)


def recorded_metrics(rec: Recording, dt_s: float) -> dict[str, Any]:
    """:func:`metrics` of the recording (its summary is teleop inspect's)."""
    ticks_t: F64 = np.arange(rec.n_ticks, dtype=np.float64) * dt_s
    return metrics(rec.summary, rec.t, rec.q_m, rec.q_s, ticks_t, rec.f_h)


def agreement(rec: Recording, res: SimResult) -> dict[str, dict[str, float]]:
    """Per site, over the ticks the log holds: RMS of q_recorded − q_replayed, the motion (RMS of
    q_recorded about its mean), their ratio ``relative``, the max difference, and ``same_packet``: of
    the ticks where the replay used a packet, the fraction where the recording used the same one."""
    out = {}
    for site, (seq, q, rx), q_rep, rx_rep in (
        ("master", rec.master, res.q_m, res.rx_seq_m),
        ("slave", rec.slave, res.q_s, res.rx_seq_s),
    ):
        ok = seq < q_rep.shape[0]
        d = q[ok] - q_rep[seq[ok]]
        with np.errstate(over="ignore", invalid="ignore"):
            rms = float(np.sqrt(np.mean(d**2))) if d.size else math.nan
            motion = float(np.sqrt(np.mean((q[ok] - q[ok].mean(axis=0)) ** 2))) if d.size else math.nan
        used = rx_rep[seq[ok]] >= 0
        same = float(np.mean((rx[ok] == rx_rep[seq[ok]])[used])) if used.any() else math.nan
        out[site] = {
            "rms": rms,
            "motion": motion,
            "relative": rms / motion if motion > 0 else math.nan,
            "max": float(np.max(np.abs(d))) if d.size else math.nan,
            "same_packet": same,
            "ticks": int(ok.sum()),
        }
    return out


# ---------------------------------------------------------------- figure


def fig_replay(rec: Recording, runs: Sequence[tuple[str, SimResult]], title: str) -> Figure:
    """Recorded and replayed side by side: positions (first joint), the tracking error |q_m − q_s|,
    the operator force (recorded, shared by every replay) and the channel energy E_ch."""
    from teleop.analysis.plotting import CHANNEL, MASTER, REF, SLAVE, _figure
    from teleop.analysis.sweep import tracking_error

    fig, ax = _figure(4, row_in=1.9, title=title)
    dt = runs[0][1].scenario.run.dt_s if runs else 1.0
    styles = ["--", ":", "-."]
    a = ax[0, 0]
    for site, (seq, q, _rx), color in (("m", rec.master, MASTER), ("s", rec.slave, SLAVE)):
        a.plot(seq * dt, q[:, 0], color=color, lw=2.2, alpha=0.45, label=f"q_{site} recorded")
    for (label, res), ls in zip(runs, styles, strict=False):
        a.plot(res.t, res.q_m[:, 0], color=MASTER, lw=1.0, ls=ls, label=f"q_m {label}")
        a.plot(res.t, res.q_s[:, 0], color=SLAVE, lw=1.0, ls=ls, label=f"q_s {label}")
    a.set_ylabel("position")
    a = ax[1, 0]
    a.plot(rec.t, tracking_error(rec.q_m, rec.q_s), color="k", lw=2.2, alpha=0.35, label="recorded")
    for (label, res), ls in zip(runs, styles, strict=False):
        a.plot(res.t, tracking_error(res.q_m, res.q_s), color="k", lw=1.0, ls=ls, label=label)
    a.set_ylabel("|q_m − q_s|")
    a = ax[2, 0]
    t = np.arange(rec.n_ticks) * dt
    for j in range(rec.f_h.shape[1]):
        a.plot(
            t, rec.f_h[:, j], color=MASTER, lw=1.0, label="F_h (recorded, applied in every replay)" if j == 0 else None
        )
    a.set_ylabel("F_h (N)")
    a = ax[3, 0]
    if rec.energy[0].size:
        a.plot(rec.energy[0], rec.energy[1], color=CHANNEL, lw=2.2, alpha=0.45, label="recorded")
    for (label, res), ls in zip(runs, styles, strict=False):
        a.plot(res.t, res.energy, color=CHANNEL, lw=1.0, ls=ls, label=label)
    a.axhline(0.0, color=REF, lw=0.6, ls=":")
    a.set_ylabel("E_ch (J)")
    a.set_xlabel("t (s)")
    for a in ax[:, 0]:
        a.legend(fontsize=7, loc="best")
    return fig
