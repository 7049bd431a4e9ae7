"""The scenario tree: one validated, frozen configuration loaded from TOML (docs/design.md §6).

Every user error raises :class:`ConfigError` naming the field, e.g.
``channel.loss.rate: must be in [0, 1), got 1.5``. The CLI prints that one line and exits 2.
Nothing here touches the network or a clock; reading the TOML file is the only I/O.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from teleop.shared.core.numbers import finite_float, short_repr

__all__ = [
    "ChannelCfg",
    "ConfigError",
    "ControlCfg",
    "EnvironmentCfg",
    "LiveCfg",
    "LossCfg",
    "OperatorCfg",
    "RobotCfg",
    "RunCfg",
    "Scenario",
    "SiteCfg",
    "apply_overrides",
    "default_bounds",
    "load_scenario",
    "loads_scenario",
    "parse_scenario",
    "scenario_toml",
]

ROBOT_MODELS = ("mass", "planar2r")
OPERATOR_KINDS = ("none", "pulse", "step", "sine", "trace")
ENVIRONMENT_KINDS = ("free", "msd", "wall")
LOSS_MODELS = ("none", "pulse", "paper", "fourier", "fejer", "bernoulli", "gilbert-elliott")
PERIODIC_FORMS = ("pulse", "paper", "fourier", "fejer")  # L(t) with a period; all but pulse are series
_SERIES = ("apply", "period_s", "rate", "terms", "phase_s")
LOSS_PARAMS = {  # the [channel.loss] keys each model reads (teleop.shared.core.loss)
    "none": (),
    "pulse": ("apply", "period_s", "rate", "phase_s"),
    "paper": _SERIES,
    "fourier": _SERIES,
    "fejer": _SERIES,
    "bernoulli": ("apply", "p"),
    "gilbert-elliott": ("apply", "p_gb", "p_bg", "loss_good", "loss_bad"),
}
LOSS_APPLY = ("scale", "drop")
ON_MISSING = ("zero", "hold")


class ConfigError(ValueError):
    """A scenario error, with the dotted path of the field at fault."""

    def __init__(self, path: str, message: str) -> None:
        super().__init__(f"{path}: {message}" if path else message)
        self.path = path


@dataclass(frozen=True)
class RunCfg:
    duration_s: float = 40.0
    rate_hz: float = 1000.0
    seed: int = 0

    @property
    def dt_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def n_ticks(self) -> int:
        return round(self.duration_s * self.rate_hz)


@dataclass(frozen=True)
class RobotCfg:
    """``mass``: M = mass (1 joint). ``planar2r``: links l1, l2 (m), masses m1, m2 (kg) at the link
    centres, uniform-rod inertias, gravity (m/s², along −y; 0 turns it off)."""

    model: str = "mass"
    mass: float = 1.0
    l1: float = 1.0
    l2: float = 1.0
    m1: float = 1.0
    m2: float = 1.0
    gravity: float = 0.0

    @property
    def n_joints(self) -> int:
        return 1 if self.model == "mass" else 2

    @property
    def n_task(self) -> int:
        return 1 if self.model == "mass" else 2


@dataclass(frozen=True)
class SiteCfg:
    robot: RobotCfg
    q0: tuple[float, ...]
    qd0: tuple[float, ...]


@dataclass(frozen=True)
class ControlCfg:
    """Wave impedance b, λ of r = q̇ + λq, coupling gains K_m, K_s (default b: no reflection)."""

    b: float = 1.2
    lam: float = 1.0
    k_m: float = 1.2
    k_s: float = 1.2


@dataclass(frozen=True)
class OperatorCfg:
    """Force on the master in task space (one entry per task coordinate)."""

    kind: str = "none"
    amplitude: tuple[float, ...] = (1.0,)
    start_s: float = 1.0
    width_s: float = 1.0
    frequency_hz: float = 0.5
    file: str = ""
    # The dashboard's hand: a spring–damper from the handle to the master's end effector.
    handle_stiffness: float = 20.0
    handle_damping: float = 2.0
    # Limits on what reaches the master (the scenario's force, the operator topic), enforced by the
    # master where a command is applied (master_site/operator.py): the applied F_h is saturated to
    # ±force_limit_n per task coordinate every tick; a pulse command stronger than that, wider than
    # pulse_max_width_s, beyond pulses_max pending, or any command faster than commands_max_hz
    # (a token bucket of commands_max_hz / 5 commands, at least 1), is rejected.
    force_limit_n: float = 50.0
    pulse_max_width_s: float = 10.0
    pulses_max: int = 32
    commands_max_hz: float = 50.0


@dataclass(frozen=True)
class EnvironmentCfg:
    """Force on the slave. msd: F_e = k(x − position) + c ẋ + m ẍ; wall: one-sided spring–damper
    along the first task coordinate when x > position, never pulling."""

    kind: str = "free"
    mass: float = 0.0
    damping: float = 0.0
    stiffness: float = 0.0
    position: tuple[float, ...] = (0.0,)


@dataclass(frozen=True)
class LossCfg:
    model: str = "none"
    apply: str = "scale"
    period_s: float = 10.0
    rate: float = 0.02
    terms: int = 20
    phase_s: float = 0.0
    p: float = 0.0
    p_gb: float = 0.01
    p_bg: float = 0.2
    loss_good: float = 0.0
    loss_bad: float = 1.0


@dataclass(frozen=True)
class ChannelCfg:
    delay_s: float = 0.0
    jitter_s: float = 0.0
    on_missing: str = "zero"
    reorder: bool = False
    loss: LossCfg = field(default_factory=LossCfg)


@dataclass(frozen=True)
class LiveCfg:
    """Settings only the live processes use (the lockstep simulator is never late)."""

    grace_ticks: int = 3
    watchdog_ms: float = 50.0
    stats_hz: float = 100.0
    state_hz: float = 1000.0  # a site's state every round(rate_hz / state_hz)-th tick (every tick up to 1 kHz)
    # Physical bounds of each site's state (the joints' units: m or rad, and per s): beyond them a
    # site reports ``diverged`` and ends. Default (see :func:`default_bounds`): q_max = 1000 × the
    # scenario's length scale (1, or the largest |q0| or |environment.position| if larger); qd_max =
    # 10 × q_max per s.
    q_max: float = 1000.0
    qd_max: float = 10000.0

    def in_bounds(self, q: Any, qd: Any) -> bool:
        """Whether every |q_i| ≤ q_max and |q̇_i| ≤ qd_max (False for NaN)."""
        return all(abs(x) <= self.q_max for x in q) and all(abs(x) <= self.qd_max for x in qd)

    def state_every(self, rate_hz: float) -> int:
        """A site publishes its state at the ticks k with k mod this = 0: round(rate_hz / state_hz),
        at least 1 (every tick when ``state_hz`` ≥ the rig's rate). Wave packets go out every tick."""
        return max(1, round(rate_hz / self.state_hz))


@dataclass(frozen=True)
class Scenario:
    run: RunCfg
    master: SiteCfg
    slave: SiteCfg
    control: ControlCfg
    operator: OperatorCfg
    environment: EnvironmentCfg
    channel: ChannelCfg
    live: LiveCfg
    title: str = ""
    description: str = ""
    base_dir: str = "."

    @property
    def n_joints(self) -> int:
        return self.master.robot.n_joints

    @property
    def input_files(self) -> list[Path]:
        """The files the scenario reads besides itself: the operator's trace, if any."""
        return [Path(self.base_dir) / self.operator.file] if self.operator.file else []


# ---------------------------------------------------------------- parsing helpers


def _table(d: Any, path: str) -> dict[str, Any]:
    if not isinstance(d, dict):
        raise ConfigError(path, f"must be a table, got {type(d).__name__}")
    return d


def _dotted(path: str, key: str) -> str:
    """The field's dotted name; top-level keys (``title``) have no leading dot."""
    return f"{path}.{key}" if path else key


def _check_keys(d: dict[str, Any], allowed: set[str], path: str) -> None:
    for k in d:
        if k not in allowed:
            raise ConfigError(_dotted(path, k), f"unknown key (allowed: {', '.join(sorted(allowed))})")


def _num(d: dict[str, Any], key: str, path: str, default: float) -> float:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ConfigError(_dotted(path, key), f"must be a number, got {short_repr(v)}")
    f = finite_float(v)
    if f is None:
        raise ConfigError(_dotted(path, key), f"must be finite, got {short_repr(v)}")
    return f + 0.0  # -0.0 is 0.0 (it was echoed back as -0.0)


def _int(d: dict[str, Any], key: str, path: str, default: int) -> int:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int):
        raise ConfigError(_dotted(path, key), f"must be an integer, got {short_repr(v)}")
    return v


def _str(d: dict[str, Any], key: str, path: str, default: str, choices: tuple[str, ...] = ()) -> str:
    v = d.get(key, default)
    if not isinstance(v, str):
        raise ConfigError(_dotted(path, key), f"must be a string, got {short_repr(v)}")
    if choices and v not in choices:
        raise ConfigError(_dotted(path, key), f"must be one of {' | '.join(choices)}, got {short_repr(v)}")
    return v


def _bool(d: dict[str, Any], key: str, path: str, default: bool) -> bool:
    v = d.get(key, default)
    if not isinstance(v, bool):
        raise ConfigError(_dotted(path, key), f"must be true or false, got {short_repr(v)}")
    return v


def _vec(d: dict[str, Any], key: str, path: str, default: tuple[float, ...] | None) -> tuple[float, ...] | None:
    if key not in d:
        return default
    v = d[key]
    if isinstance(v, int | float) and not isinstance(v, bool):
        v = [v]
    if not isinstance(v, list) or not v:
        raise ConfigError(_dotted(path, key), f"must be a non-empty list of numbers, got {short_repr(v)}")
    out = []
    for i, x in enumerate(v):
        f = finite_float(x)
        if f is None:
            raise ConfigError(f"{_dotted(path, key)}[{i}]", f"must be a finite number, got {short_repr(x)}")
        out.append(f)
    return tuple(out)


def _one_or(n: int) -> str:
    return "1" if n == 1 else f"1 or {n}"


def _range(
    path: str, v: float, lo: float | None, hi: float | None, lo_open: bool = False, hi_open: bool = False
) -> None:
    bad = (lo is not None and (v < lo or (lo_open and v == lo))) or (
        hi is not None and (v > hi or (hi_open and v == hi))
    )
    if bad:
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        lo_s = "-inf" if lo is None else f"{lo:g}"
        hi_s = "inf" if hi is None else f"{hi:g}"
        got = short_repr(v) if finite_float(v) is None else f"{v:g}"
        raise ConfigError(path, f"must be in {lb}{lo_s}, {hi_s}{rb}, got {got}")


def _robot(d: dict[str, Any], path: str, base: RobotCfg | None) -> RobotCfg:
    b = base or RobotCfg()
    _check_keys(d, {f.name for f in fields(RobotCfg)}, path)
    r = RobotCfg(
        model=_str(d, "model", path, b.model, ROBOT_MODELS),
        mass=_num(d, "mass", path, b.mass),
        l1=_num(d, "l1", path, b.l1),
        l2=_num(d, "l2", path, b.l2),
        m1=_num(d, "m1", path, b.m1),
        m2=_num(d, "m2", path, b.m2),
        gravity=_num(d, "gravity", path, b.gravity),
    )
    for name in ("mass", "l1", "l2", "m1", "m2"):
        _range(f"{path}.{name}", getattr(r, name), 0.0, None, lo_open=True)
    _range(f"{path}.gravity", r.gravity, 0.0, None)
    return r


def _site(d: dict[str, Any], path: str, robot: RobotCfg) -> SiteCfg:
    _check_keys(d, {"robot", "q0", "qd0"}, path)
    if "robot" in d:
        robot = _robot(_table(d["robot"], f"{path}.robot"), f"{path}.robot", robot)
    n = robot.n_joints
    q0 = _vec(d, "q0", path, (0.0,) * n)
    qd0 = _vec(d, "qd0", path, (0.0,) * n)
    assert q0 is not None and qd0 is not None
    for key, v in (("q0", q0), ("qd0", qd0)):
        if len(v) != n:
            raise ConfigError(_dotted(path, key), f"must have {n} entries for model {robot.model!r}, got {len(v)}")
    return SiteCfg(robot=robot, q0=q0, qd0=qd0)


def parse_scenario(raw: dict[str, Any], base_dir: str = ".") -> Scenario:
    """Validate a TOML document (already parsed) into a :class:`Scenario`."""
    sections = {"run", "robot", "master", "slave", "control", "operator", "environment", "channel", "live"}
    _check_keys(raw, sections | {"title", "description"}, "")
    title = _str(raw, "title", "", "")
    description = _str(raw, "description", "", "")

    d = _table(raw.get("run", {}), "run")
    _check_keys(d, {"duration_s", "rate_hz", "seed"}, "run")
    run = RunCfg(
        duration_s=_num(d, "duration_s", "run", RunCfg.duration_s),
        rate_hz=_num(d, "rate_hz", "run", RunCfg.rate_hz),
        seed=_int(d, "seed", "run", RunCfg.seed),
    )
    _range("run.duration_s", run.duration_s, 0.0, 86400.0, lo_open=True)
    _range("run.rate_hz", run.rate_hz, 0.0, 20000.0, lo_open=True)
    _range("run.seed", run.seed, 0, 2**63 - 1)
    if run.n_ticks < 1:
        raise ConfigError("run.duration_s", f"shorter than one tick at run.rate_hz = {run.rate_hz:g} Hz")

    robot = _robot(_table(raw.get("robot", {}), "robot"), "robot", None)
    master = _site(_table(raw.get("master", {}), "master"), "master", robot)
    slave = _site(_table(raw.get("slave", {}), "slave"), "slave", robot)
    if master.robot.n_joints != slave.robot.n_joints:
        raise ConfigError(
            "robot.model",
            f"master and slave must have the same number of joints (master.robot: {master.robot.model}, "
            f"{master.robot.n_joints}; slave.robot: {slave.robot.model}, {slave.robot.n_joints})",
        )

    d = _table(raw.get("control", {}), "control")
    _check_keys(d, {"b", "lam", "k_m", "k_s"}, "control")
    b = _num(d, "b", "control", ControlCfg.b)
    _range("control.b", b, 0.0, None, lo_open=True)
    control = ControlCfg(
        b=b,
        lam=_num(d, "lam", "control", ControlCfg.lam),
        k_m=_num(d, "k_m", "control", b),
        k_s=_num(d, "k_s", "control", b),
    )
    _range("control.lam", control.lam, 0.0, None)
    _range("control.k_m", control.k_m, 0.0, None, lo_open=True)
    _range("control.k_s", control.k_s, 0.0, None, lo_open=True)

    m = master.robot.n_task
    d = _table(raw.get("operator", {}), "operator")
    _check_keys(d, {f.name for f in fields(OperatorCfg)}, "operator")
    amp = _vec(d, "amplitude", "operator", OperatorCfg.amplitude)
    assert amp is not None
    if len(amp) == 1:
        amp = amp * m
    if len(amp) != m:
        raise ConfigError("operator.amplitude", f"must have {_one_or(m)} entries, got {len(amp)}")
    operator = OperatorCfg(
        kind=_str(d, "kind", "operator", OperatorCfg.kind, OPERATOR_KINDS),
        amplitude=amp,
        start_s=_num(d, "start_s", "operator", OperatorCfg.start_s),
        width_s=_num(d, "width_s", "operator", OperatorCfg.width_s),
        frequency_hz=_num(d, "frequency_hz", "operator", OperatorCfg.frequency_hz),
        file=_str(d, "file", "operator", OperatorCfg.file),
        handle_stiffness=_num(d, "handle_stiffness", "operator", OperatorCfg.handle_stiffness),
        handle_damping=_num(d, "handle_damping", "operator", OperatorCfg.handle_damping),
        force_limit_n=_num(d, "force_limit_n", "operator", OperatorCfg.force_limit_n),
        pulse_max_width_s=_num(d, "pulse_max_width_s", "operator", OperatorCfg.pulse_max_width_s),
        pulses_max=_int(d, "pulses_max", "operator", OperatorCfg.pulses_max),
        commands_max_hz=_num(d, "commands_max_hz", "operator", OperatorCfg.commands_max_hz),
    )
    _range("operator.force_limit_n", operator.force_limit_n, 0.0, 1e6, lo_open=True)
    _range("operator.pulse_max_width_s", operator.pulse_max_width_s, 0.0, 3600.0, lo_open=True)
    _range("operator.pulses_max", operator.pulses_max, 0, 1000)
    _range("operator.commands_max_hz", operator.commands_max_hz, 0.0, 1000.0, lo_open=True)
    for i, a in enumerate(operator.amplitude):
        if abs(a) > operator.force_limit_n:
            raise ConfigError(
                f"operator.amplitude[{i}]", f"|{a:g}| N is above operator.force_limit_n = {operator.force_limit_n:g} N"
            )
    _range("operator.width_s", operator.width_s, 0.0, None)
    _range("operator.frequency_hz", operator.frequency_hz, 0.0, run.rate_hz / 2)  # (Nyquist)
    _range("operator.handle_stiffness", operator.handle_stiffness, 0.0, None)
    _range("operator.handle_damping", operator.handle_damping, 0.0, None)
    if operator.kind == "trace":
        if not operator.file:
            raise ConfigError("operator.file", "is required for kind 'trace'")
        p = Path(base_dir) / operator.file
        if not p.is_file():  # (its content is checked where it is read: teleop.shared.core.forces.load_trace)
            what = "not a regular file" if p.exists() else "no such file"  # a FIFO or /dev/zero never ends
            raise ConfigError("operator.file", f"{what}: {p}")

    d = _table(raw.get("environment", {}), "environment")
    _check_keys(d, {f.name for f in fields(EnvironmentCfg)}, "environment")
    ms = slave.robot.n_task
    pos = _vec(d, "position", "environment", EnvironmentCfg.position)
    assert pos is not None
    if len(pos) == 1:
        pos = pos * ms
    if len(pos) != ms:
        raise ConfigError("environment.position", f"must have {_one_or(ms)} entries, got {len(pos)}")
    environment = EnvironmentCfg(
        kind=_str(d, "kind", "environment", EnvironmentCfg.kind, ENVIRONMENT_KINDS),
        mass=_num(d, "mass", "environment", EnvironmentCfg.mass),
        damping=_num(d, "damping", "environment", EnvironmentCfg.damping),
        stiffness=_num(d, "stiffness", "environment", EnvironmentCfg.stiffness),
        position=pos,
    )
    for name in ("mass", "damping", "stiffness"):
        _range(f"environment.{name}", getattr(environment, name), 0.0, None)

    d = _table(raw.get("channel", {}), "channel")
    _check_keys(d, {"delay_s", "jitter_s", "on_missing", "reorder", "loss"}, "channel")
    loss = parse_loss(_table(d.get("loss", {}), "channel.loss"), "channel.loss", LossCfg())
    channel = ChannelCfg(
        delay_s=_num(d, "delay_s", "channel", ChannelCfg.delay_s),
        jitter_s=_num(d, "jitter_s", "channel", ChannelCfg.jitter_s),
        on_missing=_str(d, "on_missing", "channel", ChannelCfg.on_missing, ON_MISSING),
        reorder=_bool(d, "reorder", "channel", ChannelCfg.reorder),
        loss=loss,
    )
    _range("channel.delay_s", channel.delay_s, 0.0, 60.0)
    _range("channel.jitter_s", channel.jitter_s, 0.0, 60.0)
    if loss.model in PERIODIC_FORMS and loss.period_s < 2.0 * run.dt_s:
        raise ConfigError(
            "channel.loss.period_s",
            f"{loss.period_s:g} s is shorter than two ticks at run.rate_hz = {run.rate_hz:g} Hz "
            "(the tick grid cannot sample the loss form)",
        )

    d = _table(raw.get("live", {}), "live")
    _check_keys(d, {f.name for f in fields(LiveCfg)}, "live")
    q_max, qd_max = default_bounds(master, slave, environment)
    live = LiveCfg(
        grace_ticks=_int(d, "grace_ticks", "live", LiveCfg.grace_ticks),
        watchdog_ms=_num(d, "watchdog_ms", "live", LiveCfg.watchdog_ms),
        stats_hz=_num(d, "stats_hz", "live", LiveCfg.stats_hz),
        state_hz=_num(d, "state_hz", "live", LiveCfg.state_hz),
        q_max=_num(d, "q_max", "live", q_max),
        qd_max=_num(d, "qd_max", "live", qd_max),
    )
    _range("live.grace_ticks", live.grace_ticks, 0, 10000)
    _range("live.watchdog_ms", live.watchdog_ms, 0.0, 600_000.0, lo_open=True)
    _range("live.stats_hz", live.stats_hz, 0.0, 10000.0, lo_open=True)
    _range("live.state_hz", live.state_hz, 0.0, 1e6, lo_open=True)
    _range("live.q_max", live.q_max, 0.0, 1e12, lo_open=True)
    _range("live.qd_max", live.qd_max, 0.0, 1e15, lo_open=True)
    for site_name, site in (("master", master), ("slave", slave)):
        for key, v, most in (("q0", site.q0, live.q_max), ("qd0", site.qd0, live.qd_max)):
            if any(abs(x) > most for x in v):
                bound = "live.q_max" if key == "q0" else "live.qd_max"
                raise ConfigError(f"{site_name}.{key}", f"is beyond {bound} = {most:g}")

    return Scenario(
        run=run,
        master=master,
        slave=slave,
        control=control,
        operator=operator,
        environment=environment,
        channel=channel,
        live=live,
        title=title,
        description=description,
        base_dir=base_dir,
    )


def default_bounds(master: SiteCfg, slave: SiteCfg, environment: EnvironmentCfg) -> tuple[float, float]:
    """(q_max, qd_max) when ``[live]`` does not set them: q_max = 1000 × the scenario's length scale
    (the largest of 1, |q0| of either site and |environment.position|), qd_max = 10 × q_max per s."""
    scale = max(1.0, *(abs(x) for x in (*master.q0, *slave.q0, *environment.position)))
    return 1000.0 * scale, 10000.0 * scale


def parse_loss(d: dict[str, Any], path: str, base: LossCfg) -> LossCfg:
    """Validate a ``[channel.loss]`` table on top of ``base`` (also used for runtime changes)."""
    _check_keys(d, {f.name for f in fields(LossCfg)}, path)
    loss = LossCfg(
        model=_str(d, "model", path, base.model, LOSS_MODELS),
        apply=_str(d, "apply", path, base.apply, LOSS_APPLY),
        period_s=_num(d, "period_s", path, base.period_s),
        rate=_num(d, "rate", path, base.rate),
        terms=_int(d, "terms", path, base.terms),
        phase_s=_num(d, "phase_s", path, base.phase_s),
        p=_num(d, "p", path, base.p),
        p_gb=_num(d, "p_gb", path, base.p_gb),
        p_bg=_num(d, "p_bg", path, base.p_bg),
        loss_good=_num(d, "loss_good", path, base.loss_good),
        loss_bad=_num(d, "loss_bad", path, base.loss_bad),
    )
    _range(f"{path}.period_s", loss.period_s, 0.0, 1e6, lo_open=True)
    _range(f"{path}.phase_s", loss.phase_s, -1e6, 1e6)  # past that, t − phase loses the tick's precision
    _range(f"{path}.rate", loss.rate, 0.0, 1.0, hi_open=True)
    _range(f"{path}.terms", loss.terms, 1, 10000)
    for name in ("p", "p_gb", "p_bg", "loss_good", "loss_bad"):
        _range(f"{path}.{name}", getattr(loss, name), 0.0, 1.0)
    return loss


def load_scenario(path: str | Path, overrides: list[str] | None = None) -> Scenario:
    """Read and validate a scenario file, with optional ``KEY=VALUE`` overrides; every problem is a
    one-line :class:`ConfigError`."""
    raw = apply_overrides(load_raw(path), overrides or [])
    return parse_scenario(raw, base_dir=str(Path(path).resolve().parent))


def _parse_value(key: str, text: str) -> Any:
    if "\n" in text or "\r" in text:
        raise ConfigError(key, "--set value must be one line")
    try:
        doc = tomllib.loads(f"v = {text}")
    except tomllib.TOMLDecodeError:
        return text  # a bare word is a string: --set channel.loss.model=fejer
    except RecursionError:
        raise ConfigError(key, "--set value is nested too deeply") from None
    return doc["v"]


def apply_overrides(raw: dict[str, Any], assignments: list[str]) -> dict[str, Any]:
    """Apply ``section.key=value`` overrides (value in TOML syntax) to a raw TOML document."""
    for a in assignments:
        if "=" not in a:
            raise ConfigError("", f"--set {a!r}: expected KEY=VALUE, e.g. channel.loss.rate=0.05")
        key, _, value = a.partition("=")
        parts = key.strip().split(".")
        if not all(part.strip() for part in parts):
            raise ConfigError("", f"--set {a!r}: the key {key.strip()!r} has an empty part (e.g. run.seed=7)")
        node = raw
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(key, "is not a table")
        v = _parse_value(key.strip(), value.strip())
        if parts[-1] == "file" and isinstance(v, str) and v and not Path(v).is_absolute():
            v = str(Path.cwd() / v)  # a file named on the command line is where the user stands
        node[parts[-1]] = v
    _check_loss_overrides(raw, [a.partition("=")[0].strip() for a in assignments])
    return raw


_LOSS_FIELDS = frozenset(f.name for f in fields(LossCfg))


def _check_loss_overrides(raw: dict[str, Any], keys: list[str]) -> None:
    """A ``--set channel.loss.X`` that the model in force does not read would change nothing (e.g.
    ``rate`` for ``bernoulli``, whose parameter is ``p``): an error naming what the model reads. Keys
    in the file itself are not checked (a scenario may keep every model's settings)."""
    ch = raw.get("channel")
    loss = ch.get("loss") if isinstance(ch, dict) else None
    model = loss.get("model", "none") if isinstance(loss, dict) else "none"
    if not isinstance(model, str) or model not in LOSS_PARAMS:
        return  # the parser names a bad model
    used = LOSS_PARAMS[model]
    for key in keys:
        name = key.removeprefix("channel.loss.")
        if key.startswith("channel.loss.") and name in _LOSS_FIELDS and name != "model" and name not in used:
            reads = ", ".join(f"channel.loss.{k}" for k in used) if used else "nothing (no loss)"
            raise ConfigError(key, f"is not used by loss model {model!r}, which reads {reads}")


def load_raw(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    try:
        return tomllib.loads(p.read_bytes().decode("utf-8-sig"))  # (a BOM from a Windows editor is fine)
    except FileNotFoundError:
        raise ConfigError("", f"{p}: no such scenario file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError("", f"{p}: cannot read: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError("", f"{p}: not valid TOML: {e}") from None
    except RecursionError:
        raise ConfigError("", f"{p}: not valid TOML: nested too deeply") from None


def with_loss(s: Scenario, loss: LossCfg, delay_s: float | None = None) -> Scenario:
    ch = replace(s.channel, loss=loss, delay_s=s.channel.delay_s if delay_s is None else delay_s)
    return replace(s, channel=ch)


# ---------------------------------------------------------------- writing a resolved scenario back


_TOML_ESCAPES = {"\n": "\\n", "\t": "\\t", "\r": "\\r"}


def _toml_str(v: str) -> str:
    """A TOML basic string: quotes, backslashes and control characters escaped (TOML allows no raw
    control character or DEL in one); a lone surrogate, which no TOML file can hold, becomes U+FFFD."""
    out = ['"']
    for ch in v:
        c = ord(ch)
        if ch in ('"', "\\"):
            out.append("\\" + ch)
        elif ch in _TOML_ESCAPES:
            out.append(_TOML_ESCAPES[ch])
        elif c < 0x20 or c == 0x7F:
            out.append(f"\\u{c:04x}")
        elif 0xD800 <= c <= 0xDFFF:
            out.append("\ufffd")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _toml_value(v: Any) -> str:
    """A scalar or a tuple of the scenario tree in TOML syntax (floats as Python's shortest
    round-trip repr, which TOML reads back to the same float)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        r = repr(v + 0.0)
        return r if any(c in r for c in ".e") else r + ".0"  # (finite: the parser refuses inf and nan)
    if isinstance(v, str):
        return _toml_str(v)
    if isinstance(v, tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {type(v).__name__}")


def _toml_table(name: str, obj: Any, skip: tuple[str, ...] = ()) -> list[str]:
    """``[name]`` and one ``key = value`` line per field of a config dataclass (sub-tables after)."""
    lines = [f"[{name}]"]
    subs: list[tuple[str, Any]] = []
    for f in fields(obj):
        if f.name in skip:
            continue
        v = getattr(obj, f.name)
        if hasattr(v, "__dataclass_fields__"):
            subs.append((f.name, v))
        else:
            lines.append(f"{f.name} = {_toml_value(v)}")
    for sub_name, sub in subs:
        lines += ["", *_toml_table(f"{name}.{sub_name}", sub)]
    return lines


def scenario_toml(s: Scenario) -> str:
    """The resolved scenario as a TOML document that :func:`loads_scenario` reads back to the same
    tree: every field written out (defaults, values derived from others such as ``control.k_m`` and
    ``live.q_max``, and ``--set`` overrides included), each site's robot in full, the operator's
    trace file as an absolute path (so the document does not depend on where it is read)."""
    op = s.operator
    if op.file:
        op = replace(op, file=str((Path(s.base_dir) / op.file).resolve()))
    lines = [f"title = {_toml_value(s.title)}", f"description = {_toml_value(s.description)}", ""]
    for name, obj in (
        ("run", s.run),
        ("master", s.master),
        ("slave", s.slave),
        ("control", s.control),
        ("operator", op),
        ("environment", s.environment),
        ("channel", s.channel),
        ("live", s.live),
    ):
        lines += [*_toml_table(name, obj), ""]
    return "\n".join(lines)


def loads_scenario(
    text: str, overrides: list[str] | None = None, base_dir: str = ".", what: str = "scenario"
) -> Scenario:
    """:func:`load_scenario` for a TOML document held in memory (``what`` names it in errors), e.g.
    the scenario a log carries (:func:`scenario_toml`)."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError("", f"{what}: not valid TOML: {e}") from None
    except RecursionError:
        raise ConfigError("", f"{what}: not valid TOML: nested too deeply") from None
    return parse_scenario(apply_overrides(raw, overrides or []), base_dir=base_dir)
