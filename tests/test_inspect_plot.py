"""``teleop inspect`` and ``teleop plot`` on real MCAP files: logs written by ``teleop sim`` (whose own
summary is the reference), a two-rig log, a hand-made "live" log, and broken files."""

from __future__ import annotations

import json
import math
import os
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleop.shared.core.messages import encode, topics
from teleop.shared.log.mcaplog import LogWriter
from tests.cli_util import teleop as run_teleop
from tests.cli_util import teleop_main

SUMMARY_KEYS = (
    "duration_s",
    "ticks",
    "rms_error",
    "max_error",
    "final_error",
    "energy_min",
    "energy_final",
    "generated",
    "delivered",
    "dropped",
    "drop_fraction",
    "lost",
    "lost_fraction",
)


def teleop(*args: str, timeout: float = 120.0, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return run_teleop(*args, timeout=timeout, env=env)


def ok(*args: str, env: dict[str, str] | None = None) -> str:
    """stdout of ``teleop ARGS`` that must succeed: in this process (tests/cli_util.py's ``teleop_main``,
    these tests are about what the commands compute), as a real process when ``env`` is given."""
    r = teleop(*args, env=env) if env is not None else teleop_main(*args)
    assert r.returncode == 0, r.stderr
    return r.stdout


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Three sim logs: fourier loss (energy generated) on rig "sim", pulse loss in drop mode with the
    window mid-run (dropped packets, seq gaps) on a rig named "lab7", and the demo's pulse in scale
    mode (nothing dropped, the L = 0 packets lost) on "scale"."""
    d = tmp_path_factory.mktemp("logs")
    runs = {
        "fourier": ["forms_fourier", "--duration", "2", "--set", "channel.loss.phase_s=1.0"],
        "drop": [
            "paper_loss2",
            "--duration",
            "1.5",
            "--rig",
            "lab7",
            "--set",
            "channel.loss.apply=drop",
            "--set",
            "channel.loss.phase_s=1.0",
        ],
        "scale": ["paper_loss2", "--duration", "2.5", "--rig", "scale"],
    }
    out: dict[str, Any] = {"dir": d}
    for name, args in runs.items():
        path = d / f"{name}.mcap"
        out[name] = (path, json.loads(ok("sim", *args, "--log", str(path), "--json")), args)
    return out


def inspect_json(path: Path, *extra: str) -> dict[str, Any]:
    return json.loads(ok("inspect", str(path), "--json", *extra))


@pytest.mark.parametrize("name,rig", [("fourier", "sim"), ("drop", "lab7"), ("scale", "scale")])
def test_inspect_summary_equals_sim(logs: dict[str, Any], name: str, rig: str) -> None:
    path, sim, _args = logs[name]
    rep = inspect_json(path)
    assert list(rep["rigs"]) == [rig]
    got = rep["rigs"][rig]["summary"]
    for k in SUMMARY_KEYS:
        assert got[k] == pytest.approx(sim[k], rel=1e-12, abs=1e-15), k
    # The runs are not trivial: something was generated or dropped.
    if name == "fourier":
        assert sim["generated"] > 0
    elif name == "drop":
        assert sim["dropped"] > 0 and sim["lost"] == sim["dropped"]
    else:  # scale mode delivers the window's packets as zero waves: lost, not dropped
        assert sim["dropped"] == 0 and sim["lost"] == 400  # 2 directions × the 0.2 s window at 1 kHz


def test_inspect_topics_rates_and_seq_gaps(logs: dict[str, Any]) -> None:
    path, sim, _args = logs["drop"]
    rep = inspect_json(path, "--rig", "lab7")
    n = sim["ticks"]
    for short in ("master/wave", "slave/wave", "master/state", "slave/state", "channel/stats"):
        t = rep["topics"][f"teleop/lab7/{short}"]
        assert t["messages"] == n
        assert t["rate_hz"] == pytest.approx(1000.0, rel=1e-9)
    assert rep["duration_s"] == pytest.approx(sim["duration_s"])
    seq = rep["rigs"]["lab7"]["seq"]
    for sender in ("master/wave", "slave/wave"):
        assert seq[sender] | {"messages": 0} == {
            "messages": 0,
            "first": 0,
            "last": n - 1,
            "gaps": 0,
            "missing": 0,
            "reordered": 0,
            "duplicates": 0,
        }
    # The loss window [1.0, 1.2) s drops about 200 packets each way (201: the window's edge falls on a
    # tick within rounding): one gap per direction, holding every dropped packet.
    for relay in ("channel/to_slave", "channel/to_master"):
        assert seq[relay]["gaps"] == 1
        assert 199 <= seq[relay]["missing"] <= 201
    assert seq["channel/to_slave"]["missing"] + seq["channel/to_master"]["missing"] == sim["dropped"]
    timing = rep["rigs"]["lab7"]["timing"]["master/state"]
    assert timing["late_us_p50"] == 0.0 and timing["late_us_p99"] == 0.0  # the lockstep simulator


def test_inspect_text_prints_the_sim_summary(logs: dict[str, Any]) -> None:
    path, _sim, args = logs["fourier"]
    sim_lines = ok("sim", *args).splitlines()[1:6]  # the Summary.lines() block of `teleop sim`
    text = ok("inspect", str(path))
    got = [line.strip() for line in text.splitlines()]
    for line in sim_lines:
        assert line.strip() in got
    assert "rig sim" in got
    assert any(line.startswith("teleop/sim/channel/stats") for line in got)


def _copy(src: Path, w: LogWriter, rename: tuple[str, str] | None = None) -> None:
    from mcap.reader import make_reader

    with open(src, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages():
            topic = ch.topic.replace(*rename) if rename else ch.topic
            w.write(topic, m.data, m.log_time, m.publish_time)


@pytest.mark.live
def test_two_rigs_in_one_log(logs: dict[str, Any], tmp_path: Path) -> None:
    both = tmp_path / "both.mcap"
    with LogWriter(both) as w:
        _copy(logs["fourier"][0], w)
        _copy(logs["drop"][0], w)
    rep = inspect_json(both)
    assert sorted(rep["rigs"]) == ["lab7", "sim"]
    for name, rig in (("fourier", "sim"), ("drop", "lab7")):
        assert rep["rigs"][rig]["summary"]["rms_error"] == pytest.approx(logs[name][1]["rms_error"], rel=1e-12)
    r = teleop("inspect", str(both), "--rig", "nope")
    assert r.returncode == 2 and "no rig 'nope'" in r.stderr and "lab7, sim" in r.stderr
    r = teleop("plot", str(both), "-o", str(tmp_path / "x.png"))
    assert r.returncode == 2 and "--rig" in r.stderr
    png = tmp_path / "lab7.png"
    ok("plot", str(both), "--rig", "lab7", "-o", str(png))
    assert_real_png(png)


def live_log(path: Path) -> None:
    """A log shaped like the live rig's: rig "demo", the two sites tick half a period apart, late_us
    0..99 µs, the master's sender skips seqs 10..14 and repeats 30, and there is no channel/stats."""
    n, dt = 400, 1e-3
    top = topics("demo")
    with LogWriter(path) as w:
        for k in range(n):
            t_m, t_s = k * dt, (k + 0.5) * dt
            ns = 1_700_000_000_000_000_000 + round(t_m * 1e9)  # wall-clock epoch ns, as the recorder writes
            state = {
                "seq": k,
                "qd": [1.0],
                "r": [0.0],
                "tau": [0.0],
                "f_ext": [0.0],
                "x": [0.0],
                "stored": 0.0,
                "rx_seq": k - 1,
                "peer": "ok",
            }
            w.write(
                top["master/state"],
                encode(state | {"t": t_m, "q": [t_m], "late_us": float(k % 100), "rx_age_us": 1500.0}),
                ns,
                ns,
            )
            w.write(
                top["slave/state"],
                encode(state | {"t": t_s, "q": [t_s - 0.1], "late_us": 3.0, "rx_age_us": -1.0 if k == 0 else 1200.0}),
                ns + 500_000,
                ns + 500_000,
            )
            if not 10 <= k < 15:
                w.write(top["master/wave"], encode({"seq": k, "t": t_m, "wave": [0.1]}), ns, ns)
            if k == 30:
                w.write(top["master/wave"], encode({"seq": k, "t": t_m, "wave": [0.1]}), ns + 1, ns + 1)
        w.write(top["events"], encode({"t": 0.2, "source": "master", "event": "hello", "detail": ""}), ns, ns)


def test_inspect_live_shaped_log(tmp_path: Path) -> None:
    path = tmp_path / "live.mcap"
    live_log(path)
    rep = inspect_json(path)
    assert list(rep["rigs"]) == ["demo"]
    r = rep["rigs"]["demo"]
    s = r["summary"]
    # q_s(t) = t − 0.1 sampled half a tick late, interpolated onto the master's ticks: error 0.1 exactly
    # (over the span both sites cover: the master's first tick precedes the slave's first).
    assert s["ticks"] == 399
    for k in ("rms_error", "max_error", "final_error"):
        assert s[k] == pytest.approx(0.1, abs=1e-12)
    assert s["energy_min"] is None and s["generated"] is None  # no channel/stats in this log
    assert r["has_stats"] is False
    lat = r["timing"]["master/state"]
    assert lat["late_us_p50"] == pytest.approx(49.5) and lat["late_us_p99"] == pytest.approx(98.01)
    assert r["timing"]["slave/state"]["no_packet"] == 1
    assert r["timing"]["slave/state"]["rx_age_us_p50"] == 1200.0
    assert r["seq"]["master/wave"] == {
        "messages": 396,
        "first": 0,
        "last": 399,
        "gaps": 1,
        "missing": 5,
        "reordered": 0,
        "duplicates": 1,
    }
    assert rep["topics"]["teleop/demo/events"]["messages"] == 1
    assert rep["topics"]["teleop/demo/master/state"]["rate_hz"] == pytest.approx(1000.0)
    text = ok("inspect", str(path))
    assert "late_us p50 50 p99 98" in text  # rounded to µs
    assert "channel         n/a (no channel/stats)" in text
    png = tmp_path / "live.png"
    ok("plot", str(path), "-o", str(png))
    assert_real_png(png)


@pytest.mark.live
def test_broken_files_are_one_line_errors(logs: dict[str, Any], tmp_path: Path) -> None:
    good = logs["fourier"][0].read_bytes()
    cases = {
        "missing": None,
        "empty": b"",
        "garbage": bytes(range(256)) * 8,
        "truncated": good[: len(good) // 2],
        "header-only": good[:40],
    }
    for name, data in cases.items():
        p = tmp_path / f"{name}.mcap"
        if data is not None:
            p.write_bytes(data)
        cmds = [["inspect", str(p)]]
        if name in ("missing", "truncated"):
            cmds += [["inspect", str(p), "--json"], ["plot", str(p), "-o", str(tmp_path / "o.png")]]
        for cmd in cmds:
            r = teleop(*cmd)
            assert r.returncode == 2, (name, cmd, r.stderr)
            lines = r.stderr.strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith(f"teleop {cmd[0]}: error: "), (name, r.stderr)
            assert "Traceback" not in r.stderr
            assert r.stdout == ""
            if name == "truncated":  # what a file still being recorded looks like, or one whose writer died
                assert "still writing it" in lines[0] and f"teleop recover {p}" in lines[0], lines[0]
        assert not (tmp_path / "o.png").exists()


def assert_real_png(path: Path) -> None:
    """A PNG with content: decodes, is a sensible size, and is not a blank or near-blank canvas."""
    from matplotlib.image import imread

    assert path.is_file() and path.stat().st_size > 20_000
    img = imread(path)[..., :3]
    h, w = img.shape[:2]
    assert h > 400 and w > 600
    assert float(img.std()) > 0.05
    ink = np.any(img < 0.85, axis=-1).mean()  # share of pixels that are not (near) white
    assert 0.02 < ink < 0.6


@pytest.mark.live
def test_plot_sim_log_without_display(logs: dict[str, Any], tmp_path: Path) -> None:
    """Agg only: plotting works with no DISPLAY even when an interactive backend is asked for."""
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"} | {"MPLBACKEND": "TkAgg"}
    png = tmp_path / "sub" / "fig.png"
    out = ok("plot", str(logs["drop"][0]), "-o", str(png), env=env)
    assert str(png) in out
    assert_real_png(png)


def test_logdata_columns(logs: dict[str, Any]) -> None:
    """The loader's arrays agree with what the sim wrote (shapes, dtypes, log-time order)."""
    from teleop.shared.log.logdata import load_log

    path, sim, _ = logs["drop"]
    log = load_log(path)
    rig = log.rig("lab7")
    st = rig.get("master/state")
    assert st is not None and len(st) == sim["ticks"]
    assert st["seq"].dtype == np.int64 and st.vec("q").shape == (sim["ticks"], 1)
    assert np.all(np.diff(st.log_time_ns) >= 0)
    ts = rig.get("channel/to_slave")
    assert ts is not None and math.isclose(float(ts.num("L").min()), 1.0)  # drop mode: delivered unscaled


_NUMBER = st.one_of(st.integers(-(2**70), 2**70), st.floats(allow_nan=False, width=64))
_VALUE = st.one_of(
    st.none(), st.booleans(), _NUMBER, st.text(max_size=3),
    st.lists(_NUMBER, min_size=1, max_size=3), st.dictionaries(st.sampled_from("xy"), _NUMBER, max_size=1),
)  # fmt: skip
_PAYLOAD = st.one_of(
    st.dictionaries(st.sampled_from(["t", "seq", "q", "odd"]), _VALUE, max_size=4).map(encode),
    st.sampled_from([b"", b"not json", b"[1, 2]", b"3", b"1,2", b'{"t": 1', b"[" * 2000]),
)


def _seen(v: Any) -> str:
    """A value of an object column as ``Stream.num`` and ``Stream.vec`` read it: numbers (and missing
    values, NaN) as floats, lists as lists of floats, anything else as itself."""
    from teleop.shared.log.logdata import _as_float

    if isinstance(v, list):
        return "L" + repr([_as_float(x) for x in v])
    if v is None or (isinstance(v, int | float) and not isinstance(v, bool)):
        return "N" + repr(_as_float(v))
    return "O" + json.dumps(v)


def _same_stream(a: Any, b: Any) -> None:
    assert (len(a), a.bad, set(a.columns)) == (len(b), b.bad, set(b.columns))
    assert np.array_equal(a.log_time_ns, b.log_time_ns) and np.array_equal(a.publish_time_ns, b.publish_time_ns)
    for k, x in a.columns.items():
        y = b.columns[k]
        assert (x.dtype, x.shape) == (y.dtype, y.shape), k
        if x.dtype == object:
            assert [_seen(v) for v in x.tolist()] == [_seen(v) for v in y.tolist()], k
        else:
            assert np.array_equal(x, y, equal_nan=True), k


@settings(max_examples=300, deadline=None)
@given(
    payloads=st.lists(_PAYLOAD, max_size=12),
    times=st.lists(st.integers(0, 2**64 - 1), min_size=12, max_size=12),
    batch=st.integers(1, 5),
)
def test_log_columns_do_not_depend_on_the_decode_batch(payloads: list[bytes], times: list[int], batch: int) -> None:
    """``load_log`` decodes a topic a batch at a time (a long log is never all dicts at once): any
    mix of payloads gives the columns, types and log-time order that one batch of the whole gives,
    and the values as ``num`` and ``vec`` read them."""
    from teleop.shared.log.logdata import _columns

    lt = times[: len(payloads)]
    pt = [(x * 7) % 2**64 for x in lt]
    _same_stream(_columns("x", lt, pt, payloads, batch=batch), _columns("x", lt, pt, payloads))


def test_log_text_columns_share_their_strings_and_order_is_kept_or_made() -> None:
    """A long log's text columns (every state's "peer": "ok" / "gone") hold one string object per
    distinct value, not one per message (≈ 50 B a message), across decode batches too. A topic
    already in log-time order comes out as it went in; one that is not, sorted by log time."""
    from teleop.shared.log.logdata import _columns

    n = 1000
    payloads = [json.dumps({"seq": k, "peer": "ok" if k % 3 else "gone"}).encode() for k in range(n)]
    s = _columns("x", list(range(n)), [3 * k for k in range(n)], payloads, batch=64)
    peer = s.columns["peer"].tolist()
    assert peer == ["ok" if k % 3 else "gone" for k in range(n)]
    assert len({id(v) for v in peer}) == 2
    assert s.columns["seq"].tolist() == list(range(n)) and s.publish_time_ns.tolist() == [3 * k for k in range(n)]
    back = _columns("x", list(range(n, 0, -1)), list(range(n)), payloads, batch=64)
    assert back.columns["seq"].tolist() == list(range(n - 1, -1, -1))
    assert back.log_time_ns.tolist() == list(range(1, n + 1))
    assert back.publish_time_ns.tolist() == list(range(n - 1, -1, -1))


@pytest.mark.parametrize("wanted", [None, ["teleop/t/slave/state", "teleop/t/channel/to_master"]])
def test_log_reading_order_is_mcaps_file_order(tmp_path: Path, wanted: list[str] | None) -> None:
    """``load_log`` reads a chunk at a time (mcap's file-order iterator decompresses the whole file
    first): the same messages, in the same order, as mcap's own reader, also for a subset of topics."""
    from mcap.reader import make_reader

    from teleop.scenarios import path as scenario_path
    from teleop.shared.core.config import load_scenario
    from teleop.shared.core.sim import simulate
    from teleop.shared.log.logdata import _file_order
    from teleop.shared.log.simlog import write_log

    path = tmp_path / "x.mcap"
    write_log(simulate(load_scenario(scenario_path("paper_loss2"), ["run.duration_s=0.5"])), path, rig="t",
              chunk_size=8 << 10)  # fmt: skip
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert len(reader.get_summary().chunk_indexes) > 20  # type: ignore[union-attr]
        ref = [
            (c.topic, m.log_time, m.publish_time, m.data)
            for _s, c, m in reader.iter_messages(wanted, log_time_order=False)
        ]
        got = list(_file_order(f, reader, wanted))
    assert got == ref
    assert len(ref) > 900


def _live_log_plus(tmp_path: Path, name: str, extra: list[tuple[str, dict[str, Any]]]) -> Path:
    """A live-shaped log of rig ``demo`` with ``extra`` (topic name, payload) messages appended."""
    src = tmp_path / "live.mcap"
    live_log(src)
    out = tmp_path / name
    top = topics("demo")
    ns = 1_700_000_000_500_000_000
    with LogWriter(out) as w:
        _copy(src, w)
        for i, (topic, msg) in enumerate(extra):
            w.write(top[topic], encode(msg), ns + i, ns + i)
    return out


@pytest.mark.live
def test_odd_values_on_the_bus_do_not_break_inspect_or_plot(tmp_path: Path) -> None:
    """The recorder writes any JSON object it hears, so a live log may hold a state with t a string, q
    null, ragged or a dict, or stats with a string energy (a stray put): inspect and plot read the
    rest, the odd values as NaN, and do not crash."""
    odd_fields: list[dict[str, Any]] = [
        {"t": "abc"}, {"q": None}, {"q": [1.0, 2.0]}, {"q": {"a": 1}}, {"q": [[1]]}, {"t": 1e999}, {"seq": 1.5}
    ]  # fmt: skip
    state: dict[str, Any] = {"t": 0.5, "q": [0.0], "late_us": 1.0}
    extra = [("master/state", state | {"seq": 500 + i} | bad) for i, bad in enumerate(odd_fields)]
    extra.append(("channel/stats", {"t": 0.5, "energy": "x", "delivered": None}))
    odd = _live_log_plus(tmp_path, "odd.mcap", extra)
    out = ok("inspect", str(odd))
    assert "demo" in out
    r = teleop("plot", str(odd), "-o", str(tmp_path / "odd.png"))
    assert r.returncode == 0, r.stderr
    assert_real_png(tmp_path / "odd.png")


@pytest.mark.live
def test_recover_never_touches_its_input_or_a_half_written_output(logs: dict[str, Any], tmp_path: Path) -> None:
    """``-o`` a hard link of the input is refused (it was truncated before being read); ``-o`` a
    directory or an unwritable place is a one-line error; an existing output is replaced only by a
    complete file."""
    src = tmp_path / "in.mcap"
    src.write_bytes(logs["scale"][0].read_bytes()[:-200])  # no footer: a killed writer's file
    before = src.read_bytes()
    link = tmp_path / "link.mcap"
    os.link(src, link)
    for out in (link, tmp_path, Path("/proc/nope.mcap")):
        r = teleop("recover", str(src), "-o", str(out))
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, (out, r.stderr)
        assert "Traceback" not in r.stderr
    assert src.read_bytes() == before
    dst = tmp_path / "fixed.mcap"
    dst.write_bytes(b"an older file")
    ok("recover", str(src), "-o", str(dst))
    assert inspect_json(dst)["messages"] > 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fixed.mcap", "in.mcap", "link.mcap"]  # no .part left


@pytest.mark.live
def test_plot_of_values_near_the_float_limit_is_a_one_line_error(tmp_path: Path) -> None:
    """Finite but huge values (a state with q = ±1e308, a wave of 1e308) made matplotlib raise
    (arange length, singular matrix) through ``teleop plot``: a one-line error, the old PNG kept."""
    huge = [
        ("master/state", {"seq": 900 + i, "t": 0.9 + i * 1e-3, "q": [q], "late_us": 1.0})
        for i, q in enumerate((1e308, -1e308))
    ]
    odd = _live_log_plus(tmp_path, "huge.mcap", huge)
    png = tmp_path / "huge.png"
    png.write_bytes(b"an older plot")
    r = teleop("plot", str(odd), "-o", str(png))
    if r.returncode == 0:  # a matplotlib that can draw it is fine too
        assert_real_png(png)
        return
    lines = [ln for ln in r.stderr.strip().splitlines() if ln]
    assert r.returncode == 2 and len(lines) == 1 and "cannot draw" in lines[0], r.stderr
    assert png.read_bytes() == b"an older plot"


def test_a_subset_of_topics_from_a_file_without_message_indexes(tmp_path: Path) -> None:
    """A writer may leave out the per-chunk message indexes (only chunk indexes): the chunk then says
    nothing of its topics and must be read, not skipped (it was: no message at all for a subset)."""
    from mcap.writer import CompressionType, IndexType, Writer

    from teleop.shared.log.logdata import load_log

    path = tmp_path / "noidx.mcap"
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=256, compression=CompressionType.ZSTD, index_types=IndexType.CHUNK)
        w.start()
        sid = w.register_schema(name="x", encoding="jsonschema", data=b"{}")
        cids = {
            t: w.register_channel(topic=t, message_encoding="json", schema_id=sid)
            for t in ("teleop/a/epoch", "teleop/a/events")
        }
        for i in range(40):
            w.add_message(
                channel_id=cids["teleop/a/events" if i % 2 else "teleop/a/epoch"],
                log_time=i,
                publish_time=i,
                data=b'{"i": %d}' % i,
            )
        w.finish()
    log = load_log(path, topics=["teleop/a/events"])
    assert len(log.streams["teleop/a/events"]) == 20 and "teleop/a/epoch" not in log.streams


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_logs_read_alike_whatever_their_compression(tmp_path: Path, compression: str) -> None:
    """Chunks are parsed straight from their bytes for zstd and none, through mcap for the rest: one
    log written three ways loads the same."""
    from mcap.writer import CompressionType, Writer

    from teleop.shared.log.logdata import load_log

    path = tmp_path / f"{compression}.mcap"
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=512, compression=CompressionType[compression.upper()])
        w.start()
        sid = w.register_schema(name="x", encoding="jsonschema", data=b"{}")
        cid = w.register_channel(topic="teleop/a/master/state", message_encoding="json", schema_id=sid)
        for i in range(300):
            w.add_message(channel_id=cid, log_time=10 * i, publish_time=10 * i + 1, sequence=i,
                          data=b'{"seq": %d, "t": %r, "q": [%r]}' % (i, i / 1000, i / 7))  # fmt: skip
        w.finish()
    st = load_log(path).streams["teleop/a/master/state"]
    assert st["seq"].tolist() == list(range(300)) and st.vec("q")[:, 0].tolist() == [i / 7 for i in range(300)]
    assert st.log_time_ns.tolist() == [10 * i for i in range(300)]
    assert st.publish_time_ns.tolist() == [10 * i + 1 for i in range(300)]


@pytest.mark.live
def test_a_corrupt_chunk_is_a_one_line_error(logs: dict[str, Any], tmp_path: Path) -> None:
    """A byte flipped inside a chunk (the file's summary intact): the CRC or zstd says so, one line."""
    from mcap.reader import make_reader

    good = logs["fourier"][0]
    with open(good, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    chunk = summary.chunk_indexes[len(summary.chunk_indexes) // 2]
    data = bytearray(good.read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length - 100] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    r = teleop("inspect", str(bad))
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "not a readable MCAP file" in lines[0], r.stderr
