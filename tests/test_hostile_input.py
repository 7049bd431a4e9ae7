"""Hostile input found in review: every case a one-line error with exit 2 (or a value read as
missing), never a traceback, and no file lost. Each test failed on the code before its fix."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import msgspec
import numpy as np
import pytest
from mcap.writer import CompressionType, Writer

from teleop.recorder.node import Recorder
from teleop.scenarios import path as scenario_path
from teleop.shared.core.commands import BadCommand, parse_command
from teleop.shared.core.config import ConfigError, apply_overrides, load_raw, load_scenario
from teleop.shared.core.errors import UserError, check_writable, write_replacing
from teleop.shared.core.messages import decode_wave
from teleop.shared.log.logdata import load_log
from teleop.shared.runtime.epoch import parse_epoch
from tests.cli_util import teleop

DEEP = b"[" * 2000 + b"]" * 2000  # past the JSON parsers' nesting limit: RecursionError, not DecodeError


def _one_line_error(res: subprocess.CompletedProcess[str]) -> str:
    """The one line of stderr (argparse's usage block no longer comes before it); exit 2, no traceback."""
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    return lines[0]


def test_deeply_nested_json_is_a_bad_message_everywhere(tmp_path: Path) -> None:
    from teleop.channel.node import _decode, _Invalid

    assert decode_wave(DEEP, 1) is None
    assert decode_wave(b'{"seq": 1, "t": 0.0, "wave": [0.1], "x": %s}' % DEEP, 1) is None
    assert parse_epoch(DEEP) is None
    with pytest.raises(BadCommand):
        parse_command(DEEP, 1)
    assert isinstance(_decode(DEEP), _Invalid)
    rec = Recorder(tmp_path / "r.mcap")
    assert rec.write("teleop/x/master/wave", 1, DEEP, None) is False and rec.bad["teleop/x/master/wave"] == 1
    rec.writer.close()


def test_deeply_nested_toml_and_set_values_are_config_errors(tmp_path: Path) -> None:
    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 500 + "]" * 500 + "\n")
    with pytest.raises(ConfigError, match="nested too deeply"):
        load_raw(deep)
    with pytest.raises(ConfigError, match="nested too deeply"):
        apply_overrides({}, ["title=" + "[" * 5000 + "]" * 5000])
    with pytest.raises(ConfigError, match="one line"):
        apply_overrides({}, ["run.seed=1\nrun.x=2"])  # the second line was silently dropped
    with pytest.raises(ConfigError, match="empty part"):
        apply_overrides({}, ["=5"])
    with pytest.raises(ConfigError, match="empty part"):
        apply_overrides({}, [".run=5"])


def test_bounds_a_run_could_not_survive() -> None:
    src = scenario_path("paper_loss2")
    with pytest.raises(ConfigError, match=r"live\.watchdog_ms"):
        load_scenario(src, ["live.watchdog_ms=1e308"])  # int(inf) killed the master
    with pytest.raises(ConfigError, match=r"operator\.frequency_hz"):
        load_scenario(src, ["operator.kind='sine'", "operator.frequency_hz=1e308"])  # NaN force
    load_scenario(src, ["live.watchdog_ms=60000", "operator.frequency_hz=100"])  # still fine


def test_a_bom_is_not_a_toml_error(tmp_path: Path) -> None:
    p = tmp_path / "bom.toml"
    p.write_bytes(b"\xef\xbb\xbf" + scenario_path("paper_loss2").read_bytes())
    assert load_scenario(p).run.rate_hz == load_scenario(scenario_path("paper_loss2")).run.rate_hz


@pytest.mark.live
def test_huge_numbers_and_times_in_a_log_read_as_values(tmp_path: Path) -> None:
    """A legal JSON int above 1e308 (a run-time settings id the relay echoes) and a log time past 2^63
    made inspect and plot raise OverflowError."""
    path = tmp_path / "odd.mcap"
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        cid = w.register_channel("teleop/r/channel/settings", "json", sid)
        for k, (lt, v) in enumerate([(5, 1), (6, 10**400), ((1 << 63) + 5, 2)]):
            w.add_message(cid, lt, json.dumps({"t": float(k), "id": v}).encode(), lt, k)
        w.finish()
    s = load_log(path).streams["teleop/r/channel/settings"]
    assert s.columns["id"][0] == 1 and np.isnan(s.columns["id"][1]) and s.log_time_ns[-1] == (1 << 63) - 1
    res = teleop("inspect", str(path))
    assert res.returncode == 0, res.stderr


@pytest.mark.live
def test_sim_never_overwrites_its_own_inputs(tmp_path: Path) -> None:
    scen = tmp_path / "my.toml"
    scen.write_bytes(scenario_path("paper_loss2").read_bytes())
    before = scen.read_bytes()
    err = _one_line_error(teleop("sim", str(scen), "--duration", "1", "--log", str(scen)))
    assert "is an input of this run" in err and scen.read_bytes() == before
    os.link(scen, tmp_path / "hard.mcap")
    _one_line_error(teleop("sim", str(scen), "--duration", "1", "--log", str(tmp_path / "hard.mcap")))
    assert scen.read_bytes() == before


def test_a_failed_write_leaves_the_old_file(tmp_path: Path) -> None:
    dst = tmp_path / "run.mcap"
    dst.write_bytes(b"the old log")

    def full_disk(part: Path) -> int:
        part.write_bytes(b"half a log")
        raise OSError(28, "No space left on device")

    with pytest.raises(UserError, match="No space left on device"):
        write_replacing(dst, "--log", full_disk)
    assert dst.read_bytes() == b"the old log" and sorted(p.name for p in tmp_path.iterdir()) == ["run.mcap"]
    assert write_replacing(dst, "--log", lambda part: part.write_bytes(b"new")) == 3 and dst.read_bytes() == b"new"


@pytest.mark.live
def test_sim_refuses_a_run_that_cannot_fit_in_memory() -> None:
    err = _one_line_error(teleop("sim", "paper_loss2", "--duration", "86400", "--set", "run.rate_hz=20000"))
    assert "ticks needs" in err and "GiB" in err


def test_memory_check_sees_cgroup_limits(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A container's memory limit is not in /proc/meminfo: the check reads the cgroup's, the tightest
    of its own and its parents', for cgroup v2 and v1."""
    import teleop.cli.sim as cmd_sim

    def files(tree: dict[str, str]) -> None:
        for rel, text in tree.items():
            (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
            (tmp_path / rel).write_text(text)

    files({
        "v2/a/memory.max": "1000000\n", "v2/a/memory.current": "400000\n",
        "v2/a/b/memory.max": "max\n", "v2/a/b/memory.current": "300000\n",
        "v2c/memory.max": "1000000\n", "v2c/memory.current": "950000\n",
        "v2c/memory.stat": "anon 100000\ninactive_file 800000\nactive_file 50000\n",
        "v1/memory/memory.limit_in_bytes": "5000\n", "v1/memory/memory.usage_in_bytes": "1000\n",
        "v1/memory/x/memory.limit_in_bytes": "9223372036854771712\n", "v1/memory/x/memory.usage_in_bytes": "9\n",
        "own_v2": "0::/a/b\n", "own_v1": "9:cpu:/x\n4:memory:/x\n0::/\n", "own_none": "0::/\n",
    })  # fmt: skip
    assert cmd_sim._cgroup_free_bytes(tmp_path / "v2", tmp_path / "own_v2") == 600000
    assert cmd_sim._cgroup_free_bytes(tmp_path / "v1", tmp_path / "own_v1") == 4000
    assert cmd_sim._cgroup_free_bytes(tmp_path / "v2", tmp_path / "own_none") is None
    # A container that is mostly page cache: the inactive file cache is given back, not in the way.
    assert cmd_sim._cgroup_free_bytes(tmp_path / "v2c", tmp_path / "own_none") == 1000000 - (950000 - 800000)
    assert cmd_sim._cgroup_free_bytes(tmp_path / "v2", tmp_path / "missing") is None

    monkeypatch.setattr(cmd_sim, "_cgroup_free_bytes", lambda: 1 << 30)  # a 1 GiB container
    assert cmd_sim._available_bytes() == 1 << 30
    s = load_scenario(scenario_path("paper_loss2"), ["run.duration_s=3600"])
    with pytest.raises(UserError, match=r"1\.0 GiB is available"):
        cmd_sim.check_memory(s, log=True)
    cmd_sim.check_memory(load_scenario(scenario_path("paper_loss2"), ["run.duration_s=600"]), log=True)


def test_outputs_that_are_not_plain_files(tmp_path: Path) -> None:
    link = tmp_path / "dangling.mcap"
    link.symlink_to(tmp_path / "nowhere" / "x.mcap")
    with pytest.raises(UserError, match="symbolic link to nothing"):
        check_writable(link, "--log")
    assert link.is_symlink() and not (tmp_path / "nowhere").exists()
    fifo = tmp_path / "fifo.mcap"
    os.mkfifo(fifo)
    with pytest.raises(UserError, match="not a regular file"):
        check_writable(fifo, "--log")  # opening it would block for ever


@pytest.mark.live
def test_figures_arguments_checked_before_simulating(tmp_path: Path) -> None:
    assert "--dpi" in _one_line_error(teleop("figures", "--out", str(tmp_path), "--dpi", "0"))
    assert "--only" in _one_line_error(teleop("figures", "--out", str(tmp_path), "--only", ","))
    (tmp_path / "sim1.png").mkdir()
    assert "is a directory" in _one_line_error(teleop("figures", "--out", str(tmp_path), "--only", "sim1", "--quick"))


@pytest.mark.live
def test_zenoh_configuration_errors_are_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json5"
    bad.write_text("{ bad")
    err = _one_line_error(teleop("channel", "paper_loss2", "--zenoh-config", str(bad), timeout=60))
    assert str(bad) in err and ".rs:" not in err
    err = _one_line_error(teleop("channel", "paper_loss2", "--listen", "tcp/127.0.0.1:99999", timeout=60))
    assert ".rs:" not in err


@pytest.mark.live
def test_recover_of_garbage_keeps_the_existing_output(tmp_path: Path) -> None:
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"\x89MCAP0\r\n" + np.random.default_rng(1).bytes(3000))
    out = tmp_path / "fixed.mcap"
    out.write_bytes(b"an earlier recovery")
    err = _one_line_error(teleop("recover", str(garbage), "-o", str(out)))
    assert "no message could be recovered" in err and out.read_bytes() == b"an earlier recovery"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fixed.mcap", "garbage.mcap"]


def test_msgspec_still_raises_recursion_error_here() -> None:
    """The premise of the fixes above (if msgspec ever turns this into a DecodeError, fine too)."""
    with pytest.raises((RecursionError, msgspec.DecodeError)):
        msgspec.json.decode(DEEP)


def test_a_trace_whose_first_row_is_bad_is_not_a_header(tmp_path: Path) -> None:
    from teleop.shared.core.forces import load_trace

    (tmp_path / "f.csv").write_text("0x1, 1\n0.5, 2\n1.0, 3\n")  # was skipped as a "header"
    with pytest.raises(ConfigError, match=r"f\.csv:1: not numbers"):
        load_trace(tmp_path / "f.csv", 1)
    (tmp_path / "g.csv").write_text("t, f\n0.5, 2\n1.0, 3\n")  # a real header still is one
    assert load_trace(tmp_path / "g.csv", 1).shape == (2, 2)


@pytest.mark.live
def test_inspect_names_what_is_wrong_with_odd_paths(tmp_path: Path) -> None:
    magic = tmp_path / "magic.mcap"
    magic.write_bytes(b"\x89MCAP0\r\n")
    assert "truncated" in _one_line_error(teleop("inspect", str(magic)))  # was "Invalid argument"
    assert "is a directory" in _one_line_error(teleop("inspect", str(tmp_path)))  # was "no such file"


@pytest.mark.live
def test_dashboard_on_an_address_of_another_machine_is_an_error_not_a_hang() -> None:
    """viser retried binding 192.0.2.1 (TEST-NET: nobody's; only a local bind is tried, nothing is
    sent) for ever, ignoring --duration and SIGTERM."""
    res = teleop("dashboard", "--host", "192.0.2.1", "--duration", "2", "--connect", "tcp/127.0.0.1:1", timeout=60)
    assert "not an address of this machine" in _one_line_error(res)


@pytest.mark.live
@pytest.mark.parametrize(
    ("flags", "says"),
    [
        (["--router", "tcp/127.0.0.1:1"], "cannot reach the router"),  # was a zenoh traceback
        (["--router-listen", "bogus"], "expected <protocol>/<host>:<port>"),  # was an IndexError
        (["--zenoh-config", "missing.json5"], "no such file"),  # was found by the router, after starting it
        (["--start-timeout", "0"], "--start-timeout"),  # killed the children mid-import
        (["--start-timeout", "nan"], "--start-timeout"),
    ],
)
def test_up_checks_its_options_before_starting_anything(tmp_path: Path, flags: list[str], says: str) -> None:
    res = teleop("up", "--no-dashboard", "--duration", "2", "--log", str(tmp_path / "x.mcap"), *flags, timeout=60)
    err = res.stderr.strip().splitlines()
    assert res.returncode == 2 and "Traceback" not in res.stderr and says in err[-1], res.stderr
    assert not any(ln.startswith("[router]") for ln in err), res.stderr


@pytest.mark.live
def test_certs_refuses_a_rig_name_no_process_accepts_and_a_relative_mount(tmp_path: Path) -> None:
    assert "--rig" in _one_line_error(teleop("certs", "--out", str(tmp_path / "a"), "--rig", "a/b"))
    assert "--mount" in _one_line_error(teleop("certs", "--out", str(tmp_path / "b"), "--mount", "rel/dir"))
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()  # nothing written


@pytest.mark.live
def test_up_refuses_a_loss_form_the_live_relay_cannot_evaluate_in_time(tmp_path: Path) -> None:
    res = teleop("up", "forms_fourier", "--set", "channel.loss.terms=10000", "--no-dashboard", "--duration", "2",
                 "--log", str(tmp_path / "x.mcap"), timeout=60)  # fmt: skip
    assert "channel.loss.terms: 10000 terms at 1000 Hz" in _one_line_error(res)
    assert not (tmp_path / "x.mcap").exists() and "[router]" not in res.stderr


@pytest.mark.live
def test_certs_hints_name_the_files_where_the_processes_see_them(tmp_path: Path) -> None:
    res = teleop("certs", "--out", str(tmp_path / "b"), "--mount", "/run/secrets", "--listen", "tls/0.0.0.0:7999")
    assert res.returncode == 0, res.stderr
    hints = [ln for ln in res.stdout.splitlines() if "--zenoh-config" in ln]
    assert len(hints) == 6 and all("--zenoh-config /run/secrets/" in ln for ln in hints), res.stdout
    assert all(str(tmp_path) not in ln for ln in hints) and "tls/<router>:7999" in hints[1]
    for ln in hints:  # each named file is one of the bundle's
        assert (tmp_path / "b" / ln.split("--zenoh-config /run/secrets/")[1].split()[0]).is_file()


@pytest.mark.live
def test_a_missing_scenario_lists_the_shipped_ones() -> None:
    err = _one_line_error(teleop("sim", "paper_loss2.toml"))  # a shipped name with .toml, not a file here
    assert "no such scenario file" in err and "paper_loss2, sim_loss2" in err


@pytest.mark.live
def test_up_never_records_over_its_own_scenario(tmp_path: Path) -> None:
    scen = tmp_path / "my.toml"
    scen.write_bytes(scenario_path("paper_loss2").read_bytes())
    before = scen.read_bytes()
    res = teleop("up", str(scen), "--log", str(scen), "--duration", "2", "--no-dashboard", timeout=60)
    assert res.returncode == 2 and "is an input of this run" in res.stderr, res.stderr
    assert scen.read_bytes() == before  # the recorder had turned it into an MCAP file


@pytest.mark.parametrize(
    "ep", ["tcp/127.0.0.1:7447#iface=lo", "tcp/127.0.0.1:7447?prio=1-7", "tcp/[fe80::1%lo]:7447", "tcp/localhost:7447"]
)
def test_router_endpoints_with_metadata_or_scope_are_accepted(ep: str) -> None:
    import argparse

    from teleop.cli.up import _check_endpoints

    _check_endpoints(argparse.Namespace(router=ep, router_listen=None, zenoh_config=None), ep)


def test_replacing_a_log_writes_through_a_symlink_and_keeps_its_mode(tmp_path: Path) -> None:
    (tmp_path / "real").mkdir()
    target = tmp_path / "real" / "target.mcap"
    target.write_bytes(b"old")
    target.chmod(0o640)
    link = tmp_path / "link.mcap"
    link.symlink_to(target)
    write_replacing(link, "--log", lambda part: part.write_bytes(b"new"))
    assert link.is_symlink() and target.read_bytes() == b"new" and (target.stat().st_mode & 0o777) == 0o640


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write in any directory")
def test_an_existing_output_in_a_read_only_directory_is_refused_first(tmp_path: Path) -> None:
    d = tmp_path / "ro"
    d.mkdir()
    (d / "run.mcap").write_bytes(b"old")
    d.chmod(0o555)
    try:
        with pytest.raises(UserError, match="cannot write in"):
            check_writable(d / "run.mcap", "--log")
    finally:
        d.chmod(0o755)


def test_say_with_stderr_closed(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    from teleop.shared.runtime.events import say

    monkeypatch.setattr(sys, "stderr", None)
    say("x", "nowhere to go")  # (started with 2>&-): no AttributeError


@pytest.mark.live
def test_a_closed_stdout_ends_a_command_quietly() -> None:
    """`teleop inspect LOG | head -1`: no BrokenPipeError traceback; the exit status of a tool ended by
    SIGPIPE."""
    import signal
    import sys

    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # buffered, as in a plain shell
    argv = [sys.executable, "-m", "teleop.cli", "sim", "paper_loss2", "--duration", "1"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True, env=env)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # before it prints its summary
    try:
        err = proc.stderr.read().decode()
        rc = proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc == 128 + signal.SIGPIPE and "Traceback" not in err and "Exception" not in err, err


@pytest.mark.live
def test_up_names_a_router_port_another_program_holds(tmp_path: Path) -> None:
    """It said, 10 s later, "cannot reach the router" (its own router had failed to listen)."""
    import socket

    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        ep = f"tcp/127.0.0.1:{held.getsockname()[1]}"
        log = str(tmp_path / "x.mcap")
        res = teleop("up", "--router-listen", ep, "--no-dashboard", "--duration", "2", "--log", log, timeout=60)
    assert f"--router-listen {ep}: cannot listen there: Address already in use" in _one_line_error(res)
    assert "[router]" not in res.stderr and not (tmp_path / "x.mcap").exists()


@pytest.mark.live
@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["up", "--log", "", "--no-dashboard", "--duration", "1"], "--log: an empty path"),
        (["record", "--log", ""], "--log: an empty path"),
        (["plot", "x.mcap", "-o", ""], "--out: an empty path"),
        (["sim", ""], "SCENARIO: an empty path"),
        (["inspect", ""], "LOG.mcap: an empty path"),
    ],
)
def test_an_empty_path_is_an_error_not_the_default(args: list[str], says: str) -> None:
    assert says in _one_line_error(teleop(*args, timeout=60))


@pytest.mark.live
@pytest.mark.parametrize(
    ("args", "says"),
    [
        (
            ["master", "paper_loss2", "--start-delay", "60"],
            "teleop master: error: argument --start-delay: '60': must be",
        ),
        (["sim", "--duration", "x", "paper_loss2"], "teleop sim: error: argument --duration: invalid float value"),
        (
            ["sim"],
            "teleop sim: error: give a SCENARIO (a file or a shipped name, see teleop scenarios) or --from-log LOG",
        ),
        (["bogus"], "teleop: error: argument COMMAND: invalid choice: 'bogus'"),
    ],
)
def test_option_errors_are_one_line_too(args: list[str], says: str) -> None:
    """argparse printed its usage block first: a bad option was several lines, unlike every other bad input."""
    assert _one_line_error(teleop(*args, timeout=60)).startswith(says)
