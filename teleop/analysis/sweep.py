"""Parameter sweeps over scenario fields (``teleop sweep``): points, validation, metrics, running,
resume and the output table.

A sweep is a list of *points*; a point is a set of ``--set`` overrides on one scenario. Every point is
validated by the scenario parser before anything runs, simulated with :func:`teleop.shared.core.sim.simulate`
(the local backend runs a chunk's points together through :func:`teleop.shared.core.batch.simulate_many`,
which gives the same numbers) and reduced to one row of metrics (``docs/sweep.md`` defines each with its
formula). The numbers of :func:`teleop.shared.core.summary.summarize_sim` are those ``teleop sim`` prints;
the metrics it lacks (error after settling, settling time, force tracking) are the pure functions below.

Points run in chunks, in a local process pool or on a Dask cluster; each finished chunk is written
atomically as one Parquet part file in the output directory, so an interrupted sweep keeps its
finished points and ``--resume`` skips them (keyed by their overrides).
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import os
import shlex
import tomllib
import uuid
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from teleop.shared.core.config import ConfigError, Scenario, apply_overrides, parse_scenario

if TYPE_CHECKING:
    from teleop.shared.core.batch import PointResult
    from teleop.shared.core.sim import SimResult
    from teleop.shared.core.summary import Summary

__all__ = [
    "HARD_MAX_POINTS",
    "MAX_POINTS_WITHOUT_YES",
    "METRICS",
    "Axis",
    "Point",
    "SweepSpec",
    "chunk_points",
    "force_tracking",
    "format_value",
    "grid_points",
    "input_end_s",
    "lhs_points",
    "metrics_row",
    "parse_axis",
    "point_metrics",
    "run_chunk",
    "settling_time_s",
    "tracking_error",
    "window_error",
]

F64 = NDArray[np.float64]

MAX_POINTS_WITHOUT_YES = 10_000  # a larger sweep needs --yes
HARD_MAX_POINTS = 10_000_000  # refused even with --yes: the list of points alone would be gigabytes
TARGET_TICKS_PER_CHUNK = 1_000_000  # ≈ 1–3 s of simulation per task: scheduling is then noise
CHUNKS_PER_WORKER = 4  # at least this many chunks per worker, for balance and a prompt Ctrl-C
PASSIVE_TOL_J = 1e-12  # the summary's tolerance on E_ch (teleop.shared.core.summary.Summary.verdict)

# The row's metrics, in column order: name → (unit, what). docs/sweep.md gives each one's formula.
METRICS: dict[str, tuple[str, str]] = {
    "duration_s": ("s", "simulated time, last tick minus first"),
    "ticks": ("", "control ticks"),
    "rms_error": ("m|rad", "RMS over the run of e = |q_m − q_s|"),
    "max_error": ("m|rad", "max of e"),
    "final_error": ("m|rad", "e at the last tick"),
    "settled_rms_error": ("m|rad", "RMS of e over t ≥ input_end_s + settle_after_s"),
    "settled_max_error": ("m|rad", "max of e over t ≥ input_end_s + settle_after_s"),
    "settling_time_s": ("s", "time after input_end_s from which e stays within settle_band × its peak"),
    "input_end_s": ("s", "time from which the operator's force F_h stays constant"),
    "force_rms_error": ("N", "RMS of |F_h − F_e| over the contact ticks (F_e ≠ 0)"),
    "force_max_error": ("N", "max of |F_h − F_e| over the contact ticks"),
    "contact_fraction": ("", "fraction of ticks with F_e ≠ 0"),
    "energy_min": ("J", "minimum of the channel energy E_ch"),
    "energy_final": ("J", "E_ch at the last tick"),
    "generated": ("J", "energy the loss stage created (|L| > 1)"),
    "delivered": ("", "packets delivered, both directions"),
    "dropped": ("", "packets dropped, both directions"),
    "drop_fraction": ("", "dropped / (delivered + dropped)"),
    "lost": ("", "packets dropped or delivered with L = 0"),
    "lost_fraction": ("", "lost / (delivered + dropped)"),
    "passive": ("", "E_ch ≥ 0 at every tick and the run did not diverge"),
    "verdict": ("", "passive | net-passive | active | diverged | unknown"),
    "verdict_text": ("", "the verdict line teleop sim prints"),
    "diverged": ("", "the state stopped being finite"),
    "diverged_t": ("s", "first time the state is not finite; −1: never"),
}


# ---------------------------------------------------------------- values and axes


def parse_value(text: str) -> Any:
    """A ``--set`` value: TOML syntax (``0.05``, ``[0.1, 0.2]``, ``"a b"``, ``true``), else a bare
    word taken as a string (``fejer``) — the rule of :func:`teleop.shared.core.config.apply_overrides`."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except (tomllib.TOMLDecodeError, RecursionError):
        return text


def format_value(v: Any) -> str:
    """The ``--set`` text of a value, read back by :func:`parse_value` as the same value (floats in
    their shortest round-trip form; lists without spaces, so a row's overrides split on blanks)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        safe = v and all(c.isalnum() or c in "-_./+" for c in v)
        return v if safe and parse_value(v) == v else _toml_string(v)
    if isinstance(v, list | tuple):
        return "[" + ",".join(format_value(x) for x in v) + "]"
    raise TypeError(f"not a scenario value: {v!r}")


def _toml_string(v: str) -> str:
    """A TOML basic string: quote and backslash escaped, control characters as \\uXXXX."""
    out = []
    for c in v:
        if c in '"\\':
            out.append("\\" + c)
        elif ord(c) < 0x20 or ord(c) == 0x7F:
            out.append(f"\\u{ord(c):04x}")
        else:
            out.append(c)
    return '"' + "".join(out) + '"'


def column_value(v: Any) -> Any:
    """How an axis value is stored in the table: numbers, booleans and strings as they are, lists
    as their ``--set`` text."""
    return format_value(v) if isinstance(v, list | tuple) else v


def _is_int_text(s: str) -> bool:
    s = s.strip().replace("_", "")
    return s.lstrip("+-").isdigit()


def _number(text: str, key: str, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ConfigError(key, f"--grid: {what} {text.strip()!r} is not a number") from None
    if not math.isfinite(v):
        raise ConfigError(key, f"--grid: {what} {text.strip()!r} is not finite")
    return v


def _split_list(text: str) -> list[str]:
    """Split on commas outside brackets and quotes: ``[1,2],[3,4]`` → two items."""
    items: list[str] = []
    cur: list[str] = []
    depth, quote = 0, ""
    for c in text:
        if quote:
            quote = "" if c == quote else quote
        elif c in "\"'":
            quote = c
        elif c == "[":
            depth += 1
        elif c == "]":
            depth -= 1
        elif c == "," and depth == 0:
            items.append("".join(cur))
            cur = []
            continue
        cur.append(c)
    items.append("".join(cur))
    return items


def _round_sig(v: float, digits: int = 12) -> float:
    """``v`` to ``digits`` significant digits: 0.30000000000000004 (linspace's) is written 0.3."""
    return float(f"{v:.{digits}g}") + 0.0


@dataclass(frozen=True)
class Axis:
    """One swept scenario field. ``values``: its levels (a grid's values, a list); ``lo``/``hi``: a
    continuous range (``--samples`` only), ``log``: sampled geometrically, ``integer``: rounded."""

    key: str
    spec: str
    values: tuple[Any, ...] = ()
    lo: float | None = None
    hi: float | None = None
    log: bool = False
    integer: bool = False

    @property
    def continuous(self) -> bool:
        return self.lo is not None

    def describe(self) -> dict[str, Any]:
        return {"key": self.key, "spec": self.spec, "values": [column_value(v) for v in self.values]}


def parse_axis(text: str, sampling: bool = False) -> Axis:
    """``KEY=VALUES``: ``a:b:n`` (n evenly spaced values from a to b), ``a:b:n:log`` (geometric),
    ``v1,v2,...`` (a list of ``--set`` values) or one value; with ``sampling`` (``--samples``) also
    ``a:b`` and ``a:b:log``, a continuous range. Integer endpoints give integers when every value is
    whole. Errors are one-line :class:`ConfigError`\\ s naming the key."""
    if "=" not in text:
        raise ConfigError("", f"--grid {text!r}: expected KEY=VALUES, e.g. channel.loss.rate=0.01:0.3:12")
    key, _, values = text.partition("=")
    key, values = key.strip(), values.strip()
    if not key or not all(p.strip() for p in key.split(".")):
        raise ConfigError("", f"--grid {text!r}: the key {key!r} has an empty part (e.g. channel.loss.rate)")
    if not values:
        raise ConfigError(key, "--grid: no values (give a:b:n or a list v1,v2,...)")
    parts = values.split(":")
    is_range = 2 <= len(parts) <= 4 and all(_looks_numeric(p) for p in parts[:2])
    if is_range:
        return _range_axis(key, values, parts, sampling)
    items = _split_list(values)
    out: list[Any] = []
    for item in items:
        if not item.strip():
            raise ConfigError(key, f"--grid: an empty item in {values!r}")
        v = parse_value(item.strip())
        if isinstance(v, float) and not math.isfinite(v):
            raise ConfigError(key, f"--grid: {item.strip()!r} is not finite")
        if isinstance(v, dict):
            raise ConfigError(key, f"--grid: {item.strip()!r} is a table, not a value")
        if any(type(v) is type(o) and v == o for o in out):
            raise ConfigError(key, f"--grid: {item.strip()!r} is listed twice")
        out.append(v)
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in out) and any(
        isinstance(v, float) for v in out
    ):
        out = [float(v) for v in out]  # one column type: 1,2.5 are floats
    return Axis(key=key, spec=values, values=tuple(out))


def _looks_numeric(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _range_axis(key: str, values: str, parts: list[str], sampling: bool) -> Axis:
    a = _number(parts[0], key, "start")
    b = _number(parts[1], key, "end")
    rest = [p.strip() for p in parts[2:]]
    log = bool(rest) and rest[-1] == "log"
    if log:
        rest = rest[:-1]
        if a <= 0 or b <= 0:
            raise ConfigError(key, f"--grid {values!r}: a log range needs a, b > 0")
    integer = _is_int_text(parts[0]) and _is_int_text(parts[1])
    if not rest:
        if not sampling:
            raise ConfigError(key, f"--grid {values!r}: a range needs a count, a:b:n (or sample it with --samples N)")
        if a == b:
            raise ConfigError(key, f"--grid {values!r}: an empty range (a = b)")
        return Axis(key=key, spec=values, lo=min(a, b), hi=max(a, b), log=log, integer=integer)
    if len(rest) != 1 or not _is_int_text(rest[0]):
        raise ConfigError(key, f"--grid {values!r}: expected a:b:n with a whole count n (or a:b:n:log)")
    n = int(rest[0])
    if n < 1:
        raise ConfigError(key, f"--grid {values!r}: an empty range (n = {n})")
    if n == 1 and a != b:
        raise ConfigError(key, f"--grid {values!r}: one value from a to b ≠ a: give n ≥ 2, or the one value")
    raw = np.geomspace(a, b, n) if log else np.linspace(a, b, n)
    vals = [_round_sig(float(v)) for v in raw]
    if integer and all(v == round(v) for v in vals):
        out: list[Any] = [round(v) for v in vals]
    else:
        out = vals
    if len(set(out)) != len(out):
        raise ConfigError(key, f"--grid {values!r}: the values repeat (too many points for the range)")
    return Axis(key=key, spec=values, values=tuple(out))


def check_axes(axes: Sequence[Axis], base_sets: Sequence[str]) -> None:
    """No key swept twice, none both swept and ``--set``."""
    seen: set[str] = set()
    set_keys = {s.partition("=")[0].strip() for s in base_sets}
    for ax in axes:
        if ax.key in seen:
            raise ConfigError(ax.key, "--grid: swept twice (give all its values in one --grid)")
        if ax.key in set_keys:
            raise ConfigError(ax.key, "both --set and --grid: drop one")
        seen.add(ax.key)


# ---------------------------------------------------------------- points


@dataclass(frozen=True)
class Point:
    """One run of the sweep: its index, the swept values (axis key → value) and the full override
    list (the sweep's ``--set`` then the swept values), which ``teleop sim SCENARIO --set ...``
    takes as they are."""

    index: int
    values: dict[str, Any]
    overrides: tuple[str, ...]

    @property
    def key(self) -> str:
        """Identity of the point for ``--resume``."""
        return "\n".join(self.overrides)


def grid_count(axes: Sequence[Axis]) -> int:
    return math.prod(len(a.values) for a in axes)


def make_points(values: Iterable[dict[str, Any]], base_sets: Sequence[str]) -> list[Point]:
    """Points in order, from dictionaries of swept values. Duplicates (``--samples`` of integer or
    listed axes can draw the same point twice) are kept once."""
    out: list[Point] = []
    seen: set[tuple[str, ...]] = set()
    for vals in values:
        ov = (*base_sets, *(f"{k}={format_value(v)}" for k, v in vals.items()))
        if ov in seen:
            continue
        seen.add(ov)
        out.append(Point(index=len(out), values=dict(vals), overrides=ov))
    return out


def grid_points(axes: Sequence[Axis], base_sets: Sequence[str] = ()) -> list[Point]:
    """The full grid, the first axis varying slowest."""
    if any(a.continuous for a in axes):
        bad = next(a for a in axes if a.continuous)
        raise ConfigError(bad.key, f"--grid {bad.spec!r}: a continuous range needs --samples N")
    keys = [a.key for a in axes]
    return make_points(
        (dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(a.values for a in axes))), base_sets
    )


def lhs_unit(n: int, dims: int, seed: int) -> F64:
    """A Latin hypercube in [0, 1)^dims: n rows; in each column every stratum [i/n, (i+1)/n) holds
    exactly one row (McKay, Beckman & Conover 1979)."""
    rng = np.random.default_rng(seed)
    u: F64 = np.empty((n, dims))
    for d in range(dims):
        u[:, d] = (rng.permutation(n) + rng.random(n)) / n
    return u


def lhs_points(axes: Sequence[Axis], n: int, seed: int, base_sets: Sequence[str] = ()) -> list[Point]:
    """``n`` Latin-hypercube samples: a continuous axis maps its stratum linearly (or geometrically)
    onto [lo, hi] (rounded to 10 significant digits, or to integers); a listed axis takes level
    ⌊u·len⌋, so each level is drawn n/len times."""
    u = lhs_unit(n, len(axes), seed)
    rows = []
    for i in range(n):
        vals: dict[str, Any] = {}
        for d, ax in enumerate(axes):
            if ax.continuous:
                assert ax.lo is not None and ax.hi is not None
                if ax.log:
                    x = math.exp(math.log(ax.lo) + u[i, d] * (math.log(ax.hi) - math.log(ax.lo)))
                else:
                    x = ax.lo + u[i, d] * (ax.hi - ax.lo)
                vals[ax.key] = round(x) if ax.integer else _round_sig(x, 10)
            else:
                vals[ax.key] = ax.values[min(int(u[i, d] * len(ax.values)), len(ax.values) - 1)]
        rows.append(vals)
    return make_points(rows, base_sets)


def read_points_file(path: str | Path, base_sets: Sequence[str] = ()) -> tuple[list[Axis], list[Point]]:
    """``--points FILE``: a CSV file whose header names the keys and whose every row is one point
    (cells in ``--set`` syntax). The axes are the columns, their values as they appear."""
    import csv

    p = Path(path)
    try:
        with open(p, newline="", encoding="utf-8-sig") as f:
            rows = list(csv.reader(f))
    except OSError as e:
        raise ConfigError("", f"--points {p}: cannot read: {e.strerror or e}") from None
    except (UnicodeDecodeError, csv.Error) as e:
        raise ConfigError("", f"--points {p}: not a CSV file: {e}") from None
    rows = [r for r in rows if any(c.strip() for c in r)]
    if len(rows) < 2:
        raise ConfigError("", f"--points {p}: needs a header of keys and at least one row")
    keys = [k.strip() for k in rows[0]]
    if len(set(keys)) != len(keys) or not all(keys):
        raise ConfigError("", f"--points {p}: the header must name each key once")
    points_vals = []
    for n, r in enumerate(rows[1:], start=2):
        if len(r) != len(keys):
            raise ConfigError("", f"--points {p}: line {n} has {len(r)} cells, the header {len(keys)}")
        points_vals.append({k: parse_value(c.strip()) for k, c in zip(keys, r, strict=True)})
    axes = []
    for k in keys:
        levels: list[Any] = []
        for vals in points_vals:
            if not any(type(vals[k]) is type(o) and vals[k] == o for o in levels):
                levels.append(vals[k])
        axes.append(Axis(key=k, spec=f"--points {p.name}", values=tuple(levels)))
    return axes, make_points(points_vals, base_sets)


# ---------------------------------------------------------------- the sweep and its validation


@dataclass(frozen=True)
class SweepSpec:
    """What every worker needs to run a point: the scenario document (so a worker on another host
    needs no file), the directory its relative paths are read from, and the metric settings."""

    scenario: str  # as the user named it (a shipped name or a path)
    raw: dict[str, Any] = field(hash=False, compare=False)
    base_dir: str = "."
    settle_after_s: float = 5.0
    settle_band: float = 0.05
    live_rules: bool = False

    def load(self, overrides: Sequence[str]) -> Scenario:
        """The scenario with ``overrides`` applied, validated (:func:`teleop.shared.core.config.load_scenario`'s
        steps, from the document already read)."""
        raw = apply_overrides(copy.deepcopy(self.raw), list(overrides))
        return parse_scenario(raw, base_dir=self.base_dir)

    def fingerprint(self) -> str:
        """What the stored rows depend on besides their overrides; ``--resume`` insists it is equal."""
        doc = {
            "raw": self.raw,
            "base_dir": self.base_dir,
            "settle_after_s": self.settle_after_s,
            "settle_band": self.settle_band,
            "live_rules": self.live_rules,
        }
        return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:16]


def validate_points(spec: SweepSpec, points: Sequence[Point]) -> list[int]:
    """Every point through the scenario validator, before anything runs; the ticks of each point.
    The first bad point is a one-line ConfigError that names the key and the point."""
    ticks = []
    for p in points:
        try:
            s = spec.load(p.overrides)
        except ConfigError as e:
            where = " ".join(f"{k}={format_value(v)}" for k, v in p.values.items())
            raise ConfigError(e.path, f"{str(e).removeprefix(f'{e.path}: ')} (point {p.index + 1} of {len(points)}: "
                              f"{where})") from None  # fmt: skip
        ticks.append(s.run.n_ticks * (1 + s.n_joints) // 2)  # the cost of a point ~ ticks × joints
    return ticks


def chunk_points(
    points: Sequence[Point],
    cost: Sequence[int],
    workers: int,
    target: int = TARGET_TICKS_PER_CHUNK,
    per_worker: int = CHUNKS_PER_WORKER,
    size: int | None = None,
) -> list[list[Point]]:
    """Consecutive chunks of about ``target`` ticks of simulation each (so scheduling a task costs
    little next to running it), but at least ``per_worker`` chunks per worker while there are points
    enough; ``size`` fixes the number of points per chunk instead."""
    if not points:
        return []
    if size is None:
        mean = max(1.0, sum(cost) / len(cost))
        size = max(1, min(int(target // mean), math.ceil(len(points) / (per_worker * max(1, workers)))))
    return [list(points[i : i + size]) for i in range(0, len(points), size)]


# ---------------------------------------------------------------- metrics (pure)


def tracking_error(q_m: F64, q_s: F64) -> F64:
    """e(t) = |q_m − q_s| (joint space), as :func:`teleop.shared.core.summary.summarize` takes it."""
    with np.errstate(over="ignore", invalid="ignore"):
        e: F64 = np.linalg.norm(np.atleast_2d(q_m) - np.atleast_2d(q_s), axis=-1)
    return e


def input_end_s(t: F64, f_h: F64) -> float:
    """The time from which the operator's force stays at its final value: the end of a pulse, the
    onset of a step, t[0] with no operator; the last tick for a force that never settles (a sine)."""
    if len(t) == 0:
        return math.nan
    f = np.asarray(f_h).reshape(len(t), -1)
    changed = np.flatnonzero(np.any(f != f[-1], axis=1))
    return float(t[0]) if changed.size == 0 else float(t[min(changed[-1] + 1, len(t) - 1)])


def window_error(t: F64, err: F64, t_from_s: float) -> tuple[float, float]:
    """(RMS, max) of ``err`` over the ticks with t ≥ ``t_from_s``; NaN if there are none."""
    sel = err[t >= t_from_s] if math.isfinite(t_from_s) else err[:0]
    if sel.size == 0:
        return math.nan, math.nan
    with np.errstate(over="ignore", invalid="ignore"):
        return float(np.sqrt(np.mean(sel**2))), float(sel.max())


def settling_time_s(t: F64, err: F64, t_from_s: float, band: float) -> float:
    """T_s = t* − t_from, t* the first tick from which e ≤ band · max_{t ≥ t_from} e for the rest of
    the run (the classic settling time, with a band relative to the peak after ``t_from_s``); 0 if e
    stays in the band throughout (or is 0), NaN if it is still outside at the last tick or not finite."""
    i0 = int(np.searchsorted(t, t_from_s)) if math.isfinite(t_from_s) else len(t)
    e = err[i0:]
    if e.size == 0 or not np.all(np.isfinite(e)):
        return math.nan
    outside = np.flatnonzero(e > band * float(e.max()))
    if outside.size == 0:
        return 0.0
    last = int(outside[-1])
    if last == e.size - 1:
        return math.nan
    return float(t[i0 + last + 1] - t_from_s)


def force_tracking(f_h: F64, f_e: F64) -> tuple[float, float, float]:
    """Force transparency: (RMS, max) of |F_h − F_e| over the contact ticks (F_e ≠ 0), and the
    fraction of ticks in contact. A transparent teleoperator makes the operator feel the
    environment's force, F_h = F_e. NaN, NaN, 0 without contact."""
    fh = np.asarray(f_h).reshape(len(f_h), -1)
    fe = np.asarray(f_e).reshape(len(f_e), -1)
    contact = np.any(fe != 0.0, axis=1)
    n = int(contact.sum())
    if n == 0:
        return math.nan, math.nan, 0.0
    with np.errstate(over="ignore", invalid="ignore"):
        d = np.linalg.norm(fh[contact] - fe[contact], axis=1)
        return float(np.sqrt(np.mean(d**2))), float(d.max()), n / len(fe)


_VERDICT_CLASS = {"passive": "passive", "net": "net-passive", "ACTIVE:": "active", "DIVERGED:": "diverged"}


def point_metrics(res: SimResult, settle_after_s: float, settle_band: float) -> dict[str, Any]:
    """The row of one run: :func:`teleop.shared.core.summary.summarize_sim` (what ``teleop sim`` prints) and the
    metrics above, in the order of :data:`METRICS`."""
    from teleop.shared.core.summary import summarize_sim

    summ = summarize_sim(res)
    err = tracking_error(res.q_m, res.q_s)
    t_in = input_end_s(res.t, res.f_h)
    settled_rms, settled_max = window_error(res.t, err, t_in + settle_after_s)
    contact = res.scenario.environment.kind != "free"
    f_rms, f_max, f_frac = force_tracking(res.f_h, res.f_e) if contact else (math.nan, math.nan, 0.0)
    settling = settling_time_s(res.t, err, t_in, settle_band)
    return _row(summ, t_in, settled_rms, settled_max, settling, f_rms, f_max, f_frac)


def metrics_row(p: PointResult) -> dict[str, Any]:
    """The row of one run of :func:`teleop.shared.core.batch.simulate_many` (the same numbers as
    :func:`point_metrics` of the same run)."""
    return _row(
        p.summary, p.input_end_s, p.settled_rms_error, p.settled_max_error, p.settling_time_s, p.force_rms_error,
        p.force_max_error, p.contact_fraction,
    )  # fmt: skip


def _row(
    summ: Summary, t_in: float, settled_rms: float, settled_max: float, settling: float, f_rms: float,
    f_max: float, f_frac: float,
) -> dict[str, Any]:  # fmt: skip
    """The metrics of :data:`METRICS`, in its order, from the summary and the further metrics."""
    text = summ.verdict()
    verdict = _VERDICT_CLASS.get(text.split(" ", 1)[0], "unknown")
    row = {
        "duration_s": summ.duration_s,
        "ticks": summ.ticks,
        "rms_error": summ.rms_error,
        "max_error": summ.max_error,
        "final_error": summ.final_error,
        "settled_rms_error": settled_rms,
        "settled_max_error": settled_max,
        "settling_time_s": settling,
        "input_end_s": t_in,
        "force_rms_error": f_rms,
        "force_max_error": f_max,
        "contact_fraction": f_frac,
        "energy_min": summ.energy_min,
        "energy_final": summ.energy_final,
        "generated": summ.generated,
        "delivered": summ.delivered,
        "dropped": summ.dropped,
        "drop_fraction": summ.drop_fraction,
        "lost": summ.lost,
        "lost_fraction": summ.lost_fraction,
        "passive": verdict in ("passive", "net-passive"),
        "verdict": verdict,
        "verdict_text": text,
        "diverged": summ.diverged_t >= 0,
        "diverged_t": summ.diverged_t,
    }
    assert list(row) == list(METRICS)
    return {k: (float(v) if isinstance(v, float | np.floating) else v) for k, v in row.items()}


# ---------------------------------------------------------------- running one chunk (in a worker)


def run_chunk(
    spec: SweepSpec, points: Sequence[Point], stop: Callable[[], bool] | None = None, batch: bool = False
) -> list[dict[str, Any]]:
    """Simulate the points of one chunk and return their rows (``stop``: checked between points; the
    rows done so far are returned). Runs in a worker process (local pool or Dask): importable by
    name, arguments picklable. ``batch`` (the local backend): the points of equal length, rate and
    model run together in one batch (:func:`teleop.shared.core.batch.simulate_many`, the same
    numbers), ``stop`` checked between such groups."""
    if batch:
        return _run_chunk_batch(spec, points, stop)
    from teleop.shared.core.sim import simulate

    rows = []
    for p in points:
        if stop is not None and stop():
            break
        s = spec.load(p.overrides)
        res = simulate(s, live_rules=spec.live_rules)
        rows.append(_point_row(p, s, point_metrics(res, spec.settle_after_s, spec.settle_band)))
    return rows


def _point_row(p: Point, s: Scenario, metrics: dict[str, Any]) -> dict[str, Any]:
    """A point's row: its index, swept values, overrides and seed, then its metrics."""
    row: dict[str, Any] = {"point": p.index}
    row |= {k: column_value(v) for k, v in p.values.items()}
    row |= {"overrides": list(p.overrides), "seed": s.run.seed}
    row |= metrics
    return row


def _run_chunk_batch(spec: SweepSpec, points: Sequence[Point], stop: Callable[[], bool] | None) -> list[dict[str, Any]]:
    """:func:`run_chunk` with ``batch``: the rows in point order."""
    from teleop.shared.core.batch import simulate_many

    loaded = [spec.load(p.overrides) for p in points]
    groups: dict[tuple[Any, ...], list[int]] = {}
    for i, s in enumerate(loaded):
        key = (s.run.n_ticks, s.run.dt_s, s.master.robot.model, s.slave.robot.model)
        groups.setdefault(key, []).append(i)
    rows: dict[int, dict[str, Any]] = {}
    for idx in groups.values():
        if stop is not None and stop():
            break
        results = simulate_many([loaded[i] for i in idx], live_rules=spec.live_rules,
                                settle_after_s=spec.settle_after_s, settle_band=spec.settle_band)  # fmt: skip
        for i, r in zip(idx, results, strict=True):
            rows[i] = _point_row(points[i], loaded[i], metrics_row(r))
    return [rows[i] for i in sorted(rows)]


# ---------------------------------------------------------------- output directory


PARTS = "parts"
META = "sweep.json"
TABLE = "results.parquet"
CSV = "results.csv"


def write_part(out_dir: Path, rows: list[dict[str, Any]]) -> Path:
    """One chunk's rows as ``parts/part-<first point>-<id>.parquet``, written beside and renamed into
    place, so a killed sweep never leaves half a part."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    d = out_dir / PARTS
    d.mkdir(parents=True, exist_ok=True)
    name = f"part-{rows[0]['point']:07d}-{uuid.uuid4().hex[:8]}.parquet"
    tmp = d / f".{name}.tmp"
    pq.write_table(pa.Table.from_pylist(rows), tmp)
    os.replace(tmp, d / name)
    return d / name


def read_parts(out_dir: Path) -> list[dict[str, Any]]:
    """Every row of every finished part (unfinished ``.tmp`` files are ignored)."""
    import pyarrow.parquet as pq

    rows: list[dict[str, Any]] = []
    for f in sorted((out_dir / PARTS).glob("part-*.parquet")):
        rows.extend(pq.read_table(f).to_pylist())
    return rows


def _csv_table(rows: list[dict[str, Any]]) -> Any:
    import pyarrow as pa

    flat = [r | {"overrides": shlex.join(r["overrides"])} for r in rows]
    return pa.Table.from_pylist(flat)


def write_results(out_dir: Path, rows: list[dict[str, Any]]) -> tuple[Path, Path]:
    """The tidy table, one row per point in point order: ``results.parquet`` (``overrides`` a list
    of strings) and ``results.csv`` (``overrides`` one shell-quoted string)."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    rows = sorted(rows, key=lambda r: r["point"])
    paths = (out_dir / TABLE, out_dir / CSV)
    tmp = [p.with_name(f".{p.name}.tmp") for p in paths]
    pq.write_table(pa.Table.from_pylist(rows), tmp[0])
    pacsv.write_csv(_csv_table(rows), tmp[1])
    for t, p in zip(tmp, paths, strict=True):
        os.replace(t, p)
    return paths


def read_table(out_dir: Path) -> list[dict[str, Any]]:
    """The rows of ``results.parquet`` (or, for a sweep that did not finish, of its parts)."""
    import pyarrow.parquet as pq

    f = out_dir / TABLE
    if f.is_file():
        rows: list[dict[str, Any]] = pq.read_table(f).to_pylist()
        return rows
    return sorted(read_parts(out_dir), key=lambda r: r["point"])


def read_meta(out_dir: Path) -> dict[str, Any] | None:
    """``sweep.json`` of an output directory (None if there is none)."""
    f = out_dir / META
    if not f.is_file():
        return None
    try:
        meta: dict[str, Any] = json.loads(f.read_text())
    except (OSError, ValueError):
        return None
    return meta


def write_meta(out_dir: Path, meta: dict[str, Any]) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = out_dir / f".{META}.tmp"
    tmp.write_text(json.dumps(meta, indent=2, default=str) + "\n")
    os.replace(tmp, out_dir / META)


def finished_rows(out_dir: Path, spec: SweepSpec, resume: bool) -> dict[str, dict[str, Any]]:
    """The rows already in ``out_dir`` (point key → row) that ``--resume`` keeps. Without
    ``--resume`` a directory holding a sweep is an error, as is one swept with another scenario or
    other metric settings."""
    from teleop.shared.core.errors import UserError

    meta = read_meta(out_dir)
    has_parts = (out_dir / PARTS).is_dir() and any((out_dir / PARTS).glob("part-*.parquet"))
    if not resume:
        if meta is not None or has_parts:
            raise UserError(
                f"--out {out_dir}: already holds a sweep; add --resume to continue it, or choose another directory"
            )
        return {}
    if meta is not None and meta.get("fingerprint") != spec.fingerprint():
        raise UserError(
            f"--resume: {out_dir} was swept with another scenario or other metric settings "
            f"(its scenario: {meta.get('scenario')}, --settle-after {meta.get('settle_after_s')}, "
            f"--settle-band {meta.get('settle_band')}); choose another --out"
        )
    done = {}
    for r in read_parts(out_dir):
        done["\n".join(r["overrides"])] = r
    return done


# ---------------------------------------------------------------- running many chunks


class StopRequest:
    """How many times the user asked to stop (SIGINT, SIGTERM): the CLI's signal handler adds one
    (a plain counter: a handler must not take locks). One: no new chunks, the running ones finish and
    are kept; two: stop at once."""

    def __init__(self) -> None:
        self.count = 0

    def __call__(self) -> bool:
        return self.count > 0


def _worker_init(sweep_pid: int) -> None:
    """A local worker: Ctrl-C is the sweep's to handle (it finishes or drops the running chunks), and
    the worker ends as soon as the sweep process is gone, whatever ended it (a pidfd watched by a
    thread: the worker's parent is the forkserver, which outlives the sweep while workers run)."""
    import signal
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        import select

        try:
            fd = os.pidfd_open(sweep_pid)
        except (OSError, AttributeError):  # no pidfd (old kernel): poll
            while True:
                try:
                    os.kill(sweep_pid, 0)
                except ProcessLookupError:
                    os._exit(1)
                except OSError:
                    pass
                threading.Event().wait(0.5)
        select.select([fd], [], [])  # readable when the process has exited
        os._exit(1)

    threading.Thread(target=watch, name="sweep-watch", daemon=True).start()


OnRows = Callable[[list[dict[str, Any]]], None]


def run_local(spec: SweepSpec, chunks: list[list[Point]], jobs: int, on_rows: OnRows, stop: StopRequest) -> bool:
    """Run the chunks on ``jobs`` local processes (forkserver: numba and threads do not survive a
    fork of a busy parent), handing each finished chunk's rows to ``on_rows`` as it completes.
    ``jobs`` = 1 runs in this process. Returns False if stopped before every chunk had run."""
    if jobs <= 1:
        for c in chunks:
            rows = run_chunk(spec, c, stop, batch=True)
            if rows:
                on_rows(rows)
            if stop():
                return False
        return True
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait

    ex = ProcessPoolExecutor(
        max_workers=min(jobs, len(chunks)) or 1,
        mp_context=multiprocessing.get_context("forkserver"),
        initializer=_worker_init,
        initargs=(os.getpid(),),
    )
    pending: set[Future[list[dict[str, Any]]]] = {ex.submit(run_chunk, spec, c, None, True) for c in chunks}
    cancelled = False
    try:
        while pending:
            if stop.count >= 2:
                return False
            if stop() and not cancelled:
                cancelled = True
                for f in pending:
                    f.cancel()
                pending = {f for f in pending if not f.cancelled()}
            done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            for f in done:
                on_rows(f.result())
    finally:
        ex.shutdown(wait=stop.count < 2, cancel_futures=True)
    return not cancelled


def run_dask(spec: SweepSpec, chunks: list[list[Point]], address: str, on_rows: OnRows, stop: StopRequest) -> bool:
    """Run the chunks as tasks on the Dask cluster whose scheduler is at ``address`` (a worker lost
    mid-task has its task run again elsewhere: the rows are the same). Returns False if stopped."""
    import time

    from teleop.shared.core.errors import UserError

    try:
        from distributed import Client
    except ImportError:
        raise UserError("--dask needs dask.distributed: .venv/bin/pip install 'dask[distributed]'") from None
    try:
        client = Client(address, timeout="15s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as e:
        raise UserError(f"--dask {address}: cannot connect to a Dask scheduler: {e}") from None
    try:
        try:
            client.wait_for_workers(1, timeout=60)
        except TimeoutError:
            raise UserError(f"--dask {address}: the scheduler has no workers (waited 60 s)") from None
        tag = uuid.uuid4().hex[:8]
        pending = [
            client.submit(run_chunk, spec, c, pure=False, key=f"teleop-sweep-{tag}-{i:06d}")
            for i, c in enumerate(chunks)
        ]
        while pending:
            if stop():
                client.cancel(pending)
                return False
            done = [f for f in pending if f.done()]
            if not done:
                time.sleep(0.1)
                continue
            for f in done:
                pending.remove(f)
                on_rows(f.result())
        return True
    finally:
        client.close(timeout=10)
