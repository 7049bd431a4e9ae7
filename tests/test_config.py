"""Scenario files (docs/design.md §6): every user error is one ConfigError naming the field; overrides; the CLI
prints that one line and exits 2."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from teleop.scenarios import path as scenario_path
from teleop.shared.core.config import ConfigError, Scenario, load_scenario, parse_scenario
from tests.cli_util import teleop

GOOD = """
[run]
duration_s = 2.0
rate_hz = 500
seed = 3

[robot]
model = "mass"
mass = 1.0

[master]
q0 = [0.0]

[slave]
q0 = [0.5]

[control]
b = 1.2
lam = 1.0

[operator]
kind = "pulse"
amplitude = 1.0
start_s = 1.0
width_s = 1.0

[environment]
kind = "msd"
damping = 1.0
stiffness = 2.0

[channel]
delay_s = 0.05
on_missing = "zero"

[channel.loss]
model = "pulse"
apply = "scale"
period_s = 10.0
rate = 0.02
terms = 20
"""


def test_good_file_loads_with_its_values(load_toml: Callable[..., Scenario]) -> None:
    s = load_toml(GOOD)
    assert s.run.rate_hz == 500.0 and s.run.duration_s == 2.0 and s.run.seed == 3
    assert s.run.n_ticks == 1000 and s.run.dt_s == pytest.approx(0.002)
    assert s.master.q0 == (0.0,) and s.slave.q0 == (0.5,) and s.slave.qd0 == (0.0,)
    assert s.control.b == 1.2 and s.control.k_m == 1.2 and s.control.k_s == 1.2  # K defaults to b
    assert s.channel.delay_s == 0.05 and s.channel.loss.rate == 0.02 and s.channel.loss.model == "pulse"
    assert s.operator.kind == "pulse" and s.environment.kind == "msd" and s.environment.stiffness == 2.0


def test_empty_file_gives_the_defaults(load_toml: Callable[..., Scenario]) -> None:
    s = load_toml("")
    assert s.n_joints == 1 and s.master.q0 == (0.0,)
    assert s.channel.loss.model == "none" and s.operator.kind == "none" and s.environment.kind == "free"


def test_gains_default_to_b_but_can_be_set(load_toml: Callable[..., Scenario]) -> None:
    s = load_toml("[control]\nb = 2.0\nk_m = 3.0\n")
    assert (s.control.k_m, s.control.k_s) == (3.0, 2.0)


def test_site_robot_override(load_toml: Callable[..., Scenario]) -> None:
    s = load_toml("[robot]\nmass = 1.0\n[slave.robot]\nmass = 3.0\n")
    assert s.master.robot.mass == 1.0 and s.slave.robot.mass == 3.0


def test_planar2r_sizes(load_toml: Callable[..., Scenario]) -> None:
    s = load_toml('[robot]\nmodel = "planar2r"\n[master]\nq0 = [0.1, 0.2]\n')
    assert s.n_joints == 2 and s.slave.q0 == (0.0, 0.0) and s.operator.amplitude == (1.0, 1.0)


# Each case: a TOML edit of GOOD (or a whole document), the field the message must name, and a phrase
# the message must contain.
BAD: list[tuple[str, str, str, str]] = [
    ("unknown top-level key", "colour = 'red'\n", "colour", "unknown key"),
    ("unknown section key", "[run]\nspeed = 1\n", "run.speed", "unknown key"),
    ("unknown nested key", "[channel.loss]\nburstiness = 1\n", "channel.loss.burstiness", "unknown key"),
    ("unknown site robot key", "[master.robot]\nwheels = 4\n", "master.robot.wheels", "unknown key"),
    ("section not a table", "run = 5\n", "run", "must be a table"),
    ("number as string", "[run]\nrate_hz = 'fast'\n", "run.rate_hz", "must be a number"),
    ("bool as number", "[control]\nb = true\n", "control.b", "must be a number"),
    ("integer field as float", "[channel.loss]\nterms = 2.5\n", "channel.loss.terms", "must be an integer"),
    ("seed as float", "[run]\nseed = 1.5\n", "run.seed", "must be an integer"),
    ("string as number", "[channel.loss]\nmodel = 3\n", "channel.loss.model", "must be a string"),
    ("bad choice", "[channel.loss]\nmodel = 'gauss'\n", "channel.loss.model", "must be one of"),
    ("bad apply", "[channel.loss]\napply = 'mask'\n", "channel.loss.apply", "must be one of"),
    ("bad robot model", "[robot]\nmodel = 'ur5'\n", "robot.model", "must be one of"),
    ("bad on_missing", "[channel]\non_missing = 'guess'\n", "channel.on_missing", "must be one of"),
    ("bool field", "[channel]\nreorder = 1\n", "channel.reorder", "true or false"),
    ("rate = 1", "[channel.loss]\nrate = 1.0\n", "channel.loss.rate", "[0, 1)"),
    ("rate > 1", "[channel.loss]\nrate = 1.5\n", "channel.loss.rate", "got 1.5"),
    ("rate < 0", "[channel.loss]\nrate = -0.01\n", "channel.loss.rate", "[0, 1)"),
    ("b = 0", "[control]\nb = 0.0\n", "control.b", "(0, inf]"),
    ("b < 0", "[control]\nb = -1.2\n", "control.b", "got -1.2"),
    ("k_m = 0", "[control]\nk_m = 0.0\n", "control.k_m", "(0, inf]"),
    ("lam < 0", "[control]\nlam = -1.0\n", "control.lam", "must be in"),
    ("rate_hz = 0", "[run]\nrate_hz = 0\n", "run.rate_hz", "(0, 20000]"),
    ("rate_hz < 0", "[run]\nrate_hz = -100\n", "run.rate_hz", "must be in"),
    ("duration 0", "[run]\nduration_s = 0.0\n", "run.duration_s", "must be in"),
    ("nan", "[run]\nduration_s = nan\n", "run.duration_s", "finite"),
    ("inf", "[channel]\ndelay_s = inf\n", "channel.delay_s", "finite"),
    ("negative delay", "[channel]\ndelay_s = -0.1\n", "channel.delay_s", "must be in"),
    ("negative jitter", "[channel]\njitter_s = -0.1\n", "channel.jitter_s", "must be in"),
    ("period 0", "[channel.loss]\nperiod_s = 0.0\n", "channel.loss.period_s", "must be in"),
    ("terms 0", "[channel.loss]\nterms = 0\n", "channel.loss.terms", "must be in"),
    ("p > 1", "[channel.loss]\np = 1.2\n", "channel.loss.p", "[0, 1]"),
    ("p_gb < 0", "[channel.loss]\np_gb = -0.1\n", "channel.loss.p_gb", "[0, 1]"),
    ("mass 0", "[robot]\nmass = 0.0\n", "robot.mass", "must be in"),
    ("q0 too long", "[master]\nq0 = [0.0, 1.0]\n", "master.q0", "must have 1 entries"),
    ("q0 empty", "[slave]\nq0 = []\n", "slave.q0", "non-empty list"),
    ("q0 entry not a number", "[slave]\nq0 = ['a']\n", "slave.q0[0]", "finite number"),
    ("qd0 for planar2r too short", "[robot]\nmodel='planar2r'\n[master]\nqd0 = [0.1]\n", "master.qd0", "must have 2"),
    ("joint counts differ", "[slave.robot]\nmodel = 'planar2r'\n", "robot.model", "slave.robot: planar2r, 2"),
    (
        "master's differs",
        "[robot]\nmodel = 'planar2r'\n[master.robot]\nmodel = 'mass'\n",
        "robot.model",
        "master.robot: mass, 1",
    ),
    ("amplitude length", "[robot]\nmodel='planar2r'\n[operator]\namplitude=[1,2,3]\n", "operator.amplitude", "1 or 2"),
    ("negative stiffness", "[environment]\nstiffness = -2.0\n", "environment.stiffness", "must be in"),
    ("trace without file", "[operator]\nkind = 'trace'\n", "operator.file", "required"),
    ("trace file missing", "[operator]\nkind = 'trace'\nfile = 'nope.csv'\n", "operator.file", "no such file"),
    ("title not a string", "title = 5\n", "title", "must be a string"),
    # TOML integers have any number of digits; float() of this one raises OverflowError.
    ("huge integer", f"[channel]\ndelay_s = 1{'0' * 400}\n", "channel.delay_s", "must be finite, got an integer of"),
    ("huge integer count", f"[channel.loss]\nterms = 1{'0' * 400}\n", "channel.loss.terms", "must be in [1, 10000]"),
    ("huge integer entry", f"[master]\nq0 = [-1{'0' * 400}]\n", "master.q0[0]", "finite number"),
]


@pytest.mark.parametrize(("case", "text", "field", "phrase"), BAD, ids=[b[0] for b in BAD])
def test_bad_input_names_the_field(
    scenario_file: Callable[..., Path], case: str, text: str, field: str, phrase: str
) -> None:
    with pytest.raises(ConfigError) as info:
        load_scenario(scenario_file(text))
    msg = str(info.value)
    assert info.value.path == field, msg
    assert msg.startswith(f"{field}: "), msg
    assert phrase in msg, msg
    assert "\n" not in msg


def test_bad_input_check_fails_on_a_good_file(load_toml: Callable[..., Scenario]) -> None:
    """The cases above are edits: the same sections written correctly load fine."""
    load_toml("[channel.loss]\nrate = 0.999\n[control]\nb = 0.001\n[run]\nrate_hz = 1\n[master]\nq0 = [1.0]\n")


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such scenario file") as info:
        load_scenario(tmp_path / "absent.toml")
    assert "absent.toml" in str(info.value)


def test_invalid_toml(scenario_file: Callable[..., Path]) -> None:
    with pytest.raises(ConfigError, match="not valid TOML") as info:
        load_scenario(scenario_file("[run\nrate_hz = = 3\n"))
    assert "scenario.toml" in str(info.value) and "\n" not in str(info.value)


def test_unreadable_file(tmp_path: Path) -> None:
    bad_utf8 = tmp_path / "binary.toml"
    bad_utf8.write_bytes(b"title = '\xff\xfe'\n")
    with pytest.raises(ConfigError, match="cannot read"):
        load_scenario(bad_utf8)
    with pytest.raises(ConfigError, match="cannot read"):
        load_scenario(tmp_path)  # a directory


def test_trace_file_relative_to_the_scenario(scenario_file: Callable[..., Path]) -> None:
    scenario_file("t, f\n0, 0\n1, 1\n", name="force.csv")
    s = load_scenario(scenario_file("[operator]\nkind = 'trace'\nfile = 'force.csv'\n"))
    assert s.operator.file == "force.csv" and Path(s.base_dir, s.operator.file).is_file()


# ------------------------------------------------------------------ overrides


def test_overrides(scenario_file: Callable[..., Path]) -> None:
    path = scenario_file(GOOD)
    s = load_scenario(path, ["channel.loss.rate=0.05", "channel.loss.model=fejer", "run.seed=9", "master.q0=[0.25]"])
    assert s.channel.loss.rate == 0.05 and s.channel.loss.model == "fejer"
    assert s.run.seed == 9 and s.master.q0 == (0.25,)
    # New sections and keys can be created, and they are validated like the file.
    assert load_scenario(path, ["live.grace_ticks=5"]).live.grace_ticks == 5
    assert load_scenario(path, []).channel.loss.rate == 0.02


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ("channel.loss.rate=1.5", "channel.loss.rate"),
        ("channel.loss.colour=1", "channel.loss.colour"),
        ("run.rate_hz=fast", "run.rate_hz"),
        ("control.b=0", "control.b"),
    ],
)
def test_bad_overrides_name_the_field(scenario_file: Callable[..., Path], override: str, field: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_scenario(scenario_file(GOOD), [override])
    assert info.value.path == field


def test_an_override_the_loss_model_does_not_read_is_an_error(scenario_file: Callable[..., Path]) -> None:
    """``--set channel.loss.rate=0.5`` with ``bernoulli`` was accepted and changed nothing (its
    parameter is ``p``): the run was lossless and looked right. Now it is an error naming what the
    model reads, whatever the order of the overrides; what the model reads, and the file's own keys
    for other models, are fine."""
    path = scenario_file(GOOD)  # model pulse, with rate, period_s, ...
    cases = [
        (["channel.loss.model=bernoulli", "channel.loss.rate=0.5"], "channel.loss.rate", "channel.loss.p"),
        (["channel.loss.p=0.5"], "channel.loss.p", "channel.loss.rate"),
        (["channel.loss.terms=50", "channel.loss.model=pulse"], "channel.loss.terms", "channel.loss.period_s"),
        (["channel.loss.model=none", "channel.loss.apply=drop"], "channel.loss.apply", "nothing"),
        (["channel.loss.model=gilbert-elliott", "channel.loss.p=0.1"], "channel.loss.p", "channel.loss.p_gb"),
    ]
    for sets, field, reads in cases:
        with pytest.raises(ConfigError) as info:
            load_scenario(path, sets)
        assert info.value.path == field and reads in str(info.value) and "\n" not in str(info.value), sets
    assert load_scenario(path, ["channel.loss.model=bernoulli", "channel.loss.p=0.5"]).channel.loss.p == 0.5
    assert load_scenario(path, ["channel.loss.model=pulse", "channel.loss.phase_s=1"]).channel.loss.phase_s == 1
    assert load_scenario(path, ["channel.loss.model=none"]).channel.loss.rate == 0.02  # the file's rate stays


def test_override_without_equals(scenario_file: Callable[..., Path]) -> None:
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        load_scenario(scenario_file(GOOD), ["channel.loss.rate"])


def test_parse_scenario_is_the_same_validation() -> None:
    with pytest.raises(ConfigError) as info:
        parse_scenario({"channel": {"loss": {"rate": 2.0}}})
    assert info.value.path == "channel.loss.rate"


def test_config_is_frozen(load_toml: Callable[..., Scenario]) -> None:
    s = load_toml(GOOD)
    with pytest.raises(AttributeError):
        s.channel.loss.rate = 0.5  # type: ignore[misc]


# ------------------------------------------------------------------ the CLI


def _teleop(*args: str) -> tuple[int, str, str]:
    r = teleop(*args)
    return r.returncode, r.stdout, r.stderr


@pytest.mark.live
def test_cli_reports_a_bad_scenario_in_one_line(scenario_file: Callable[..., Path]) -> None:
    bad = scenario_file("[channel.loss]\nrate = 1.5\n", name="BAD.toml")
    rc, out, err = _teleop("sim", str(bad))
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "channel.loss.rate" in lines[0] and "1.5" in lines[0]
    assert "Traceback" not in err and out == ""


@pytest.mark.live
@pytest.mark.parametrize(
    ("argv", "option"),
    [
        (("master", "paper_loss2", "--start-delay", "nan"), "--start-delay"),
        (("master", "paper_loss2", "--start-delay", "61"), "--start-delay"),  # followers would never join
        (("slave", "paper_loss2", "--duration", "-1"), "--duration"),
        (("channel", "paper_loss2", "--duration", "inf"), "--duration"),
        (("slave", "paper_loss2", "--spin-us", "1e999"), "--spin-us"),
        (("up", "--duration", "nan"), "--duration"),
        (("up", "--rt-priority", "200"), "--rt-priority"),
        (("up", "--port", "0"), "--port"),
    ],
)
def test_cli_rejects_out_of_range_options(argv: tuple[str, ...], option: str) -> None:
    """Checked before anything starts: exit 2, and the last line names the option and its range."""
    rc, _out, err = _teleop(*argv)
    assert rc == 2, err
    assert f"argument {option}: " in err.strip().splitlines()[-1] and "must be in" in err, err


@pytest.mark.live
def test_cli_checks_its_output_and_run_before_working(tmp_path: Path) -> None:
    """Each is one line and exit 2, before any work: an unwritable log for sim (it ran the whole
    simulation first) and up (it started processes first), a run shorter than a tick, a non-text
    trace, a bad rig name, a plot format; and ``record`` whose bus cannot open leaves an existing
    log as it was (it was truncated)."""
    binary = tmp_path / "trace.csv"
    binary.write_bytes(b"\xff\xfe\x00 not text")
    keep = tmp_path / "keep.mcap"
    keep.write_bytes(b"\x89MCAP0\r\n an existing log")
    cases = [
        (("sim", "paper_loss2", "--log", str(tmp_path)), "is a directory"),
        (("sim", "paper_loss2", "--log", "/proc/nope/x.mcap"), "cannot write"),
        (("up", "--log", "/proc/nope/x.mcap", "--no-dashboard"), "cannot write"),
        (("sim", "paper_loss2", "--duration", "0.0004"), "shorter than one tick"),
        (("sim", "paper_loss2", "--set", "operator.kind='trace'", "--set", f"operator.file='{binary}'"), "not a text"),
        (("sim", "paper_loss2", "--rig", "a/b"), "--rig"),
        (("plot", str(keep), "-o", str(tmp_path / "fig.foo")), "must end in"),
        (("record", "--log", str(keep), "--connect", "garbage"), "zenoh configuration"),
    ]
    for argv, phrase in cases:
        rc, _out, err = _teleop(*argv)
        lines = err.strip().splitlines()
        assert rc == 2 and len(lines) == 1 and phrase in lines[0], (argv, err)
    assert keep.read_bytes() == b"\x89MCAP0\r\n an existing log"
    assert not list(tmp_path.glob("*.mcap"))[1:] and not (tmp_path / "fig.foo").exists()


def test_a_file_named_by_set_is_relative_to_where_the_user_stands(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``--set operator.file=trace.csv`` with a shipped scenario means ./trace.csv, not a file next to
    the shipped scenario (a file named inside a scenario stays relative to that scenario)."""
    (tmp_path / "trace.csv").write_text("t,f\n0,0\n1,1\n")
    monkeypatch.chdir(tmp_path)
    s = load_scenario(
        scenario_path("paper_loss2"), ["operator.kind='trace'", "operator.file='trace.csv'", "run.duration_s=1"]
    )
    assert Path(s.operator.file or "").resolve() == (tmp_path / "trace.csv").resolve()


def test_an_empty_scenario_gets_each_tables_dataclass_defaults() -> None:
    """Defaults are written once, on the dataclasses: the parser reads them from there."""
    from teleop.shared.core import config as c

    s = parse_scenario({})
    assert s.run == c.RunCfg() and s.control == c.ControlCfg() and s.operator == c.OperatorCfg()
    assert s.environment == c.EnvironmentCfg() and s.channel == c.ChannelCfg() and s.channel.loss == c.LossCfg()
    assert s.live == c.LiveCfg() and s.master.robot == c.RobotCfg()


def test_state_rate_decimates_above_it_and_is_checked(scenario_file: Callable[..., Path]) -> None:
    """``live.state_hz`` (1000): a state every tick up to 1 kHz, every round(rate / state_hz)-th tick
    above; a rate of 0 or below is one line naming the key; the old ``state_every`` is an unknown key."""
    path = scenario_file(GOOD)
    live = load_scenario(path, []).live
    assert [live.state_every(r) for r in (250.0, 1000.0, 1500.0, 2000.0, 4000.0)] == [1, 1, 2, 2, 4]
    assert load_scenario(path, ["live.state_hz=100"]).live.state_every(1000.0) == 10
    for bad in ("0", "-5", "nan"):
        with pytest.raises(ConfigError, match=r"live\.state_hz"):
            load_scenario(path, [f"live.state_hz={bad}"])
    with pytest.raises(ConfigError, match=r"state_every"):
        load_scenario(path, ["live.state_every=2"])
