"""The simulator's MCAP log: the bulk writer (``write_log`` → ``mcaplog.write_bulk``) against the
straightforward one (``write_log_stream``: one dict and one mcap ``Writer.add_message`` per message),
against the simulation it records, and read by a second, independent reader (the official TypeScript
``@mcap/core``, tests/ts_reader/).

Scenarios are short and chosen for what they exercise in the log: delays (release ticks later than
publish ticks), jitter with drops (gaps, several packets released on one tick), everything lost
(empty channel topics), 2-DOF payloads, and small chunks (many chunks, messages indexed across them).
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
import shutil
import signal
import subprocess
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from teleop.shared.core.config import parse_scenario
from teleop.shared.core.messages import topics
from teleop.shared.core.sim import SimResult, simulate
from teleop.shared.log.mcaplog import BulkWriter, LogWriter, write_bulk
from teleop.shared.log.simlog import SLICE_TICKS, encode_log, write_log, write_log_stream

REPO = Path(__file__).resolve().parent.parent
TS_READER = REPO / "tests" / "ts_reader"

BASE: dict[str, Any] = {
    "run": {"duration_s": 1.0, "rate_hz": 1000, "seed": 7},
    "robot": {"model": "mass", "mass": 1.0},
    "master": {"q0": [0.0]},
    "slave": {"q0": [0.5]},
    "control": {"b": 1.2, "lam": 1.0},
    "operator": {"kind": "pulse", "amplitude": 1.0, "start_s": 0.2, "width_s": 0.5},
    "environment": {"kind": "msd", "damping": 1.0, "stiffness": 2.0},
    "channel": {"delay_s": 0.0, "loss": {"model": "pulse", "rate": 0.1, "period_s": 1.0}},
}


def _scenario(**sections: dict[str, Any]) -> dict[str, Any]:
    raw = copy.deepcopy(BASE)
    for name, table in sections.items():
        raw[name] = {**raw.get(name, {}), **table}
    return raw


SCENARIOS: dict[str, dict[str, Any]] = {
    "paper_pulse": _scenario(),
    "delay_hold": _scenario(channel={"delay_s": 0.03, "on_missing": "hold"}),
    "jitter_drop": _scenario(
        channel={"delay_s": 0.005, "jitter_s": 0.02, "loss": {"model": "fejer", "apply": "drop", "rate": 0.2}}
    ),
    "all_lost": _scenario(channel={"loss": {"model": "bernoulli", "p": 1.0, "apply": "drop"}}),
    "planar2r": _scenario(
        robot={"model": "planar2r", "l1": 1.0, "l2": 0.8, "m1": 1.2, "m2": 0.7, "gravity": 9.81},
        master={"q0": [0.3, 0.5], "qd0": [0.1, -0.2]},
        slave={"q0": [0.6, 0.2]},
        environment={"kind": "msd", "mass": 0.3, "damping": 1.0, "stiffness": 5.0, "position": [1.0, 0.8]},
        channel={"delay_s": 0.01},
    ),
}


@pytest.fixture(scope="module")
def results() -> dict[str, SimResult]:
    return {name: simulate(parse_scenario(raw)) for name, raw in SCENARIOS.items()}


def _messages(path: Path, log_time_order: bool) -> list[tuple[str, int, int, int, Any]]:
    with open(path, "rb") as f:
        return [
            (ch.topic, m.log_time, m.publish_time, m.sequence, json.loads(m.data))
            for _s, ch, m in make_reader(f).iter_messages(log_time_order=log_time_order)
        ]


def _summary(path: Path) -> dict[str, Any]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        s = reader.get_summary()
        assert s is not None and s.statistics is not None
        meta = [(m.name, m.metadata) for m in reader.iter_metadata()]
    st = s.statistics
    return {
        "header": (header.profile, header.library),
        "schemas": {i: (x.name, x.encoding, x.data) for i, x in s.schemas.items()},
        "channels": {i: (c.topic, c.message_encoding, c.schema_id) for i, c in s.channels.items()},
        "statistics": (
            st.message_count, st.schema_count, st.channel_count, st.chunk_count, st.attachment_count,
            st.metadata_count, st.message_start_time, st.message_end_time, dict(st.channel_message_counts),
        ),
        "chunks": [
            (c.message_start_time, c.message_end_time, c.uncompressed_size, sorted(c.message_index_offsets))
            for c in s.chunk_indexes
        ],
        "metadata": meta,
    }  # fmt: skip


@pytest.mark.parametrize(
    ("name", "chunk_size"), [*((name, 32 << 10) for name in SCENARIOS), ("paper_pulse", 4 << 20), ("planar2r", 4 << 20)]
)
def test_bulk_log_reads_as_the_stream_writers(
    results: dict[str, SimResult], tmp_path: Path, name: str, chunk_size: int
) -> None:
    """Same topics, counts, log/publish times, sequences and decoded payloads, message by message, in
    file order and in log-time order; same header, schemas, channels, statistics, chunks, metadata."""
    res = results[name]
    bulk, ref = tmp_path / "bulk.mcap", tmp_path / "stream.mcap"
    n_bulk = write_log(res, bulk, rig="t", scenario_path=name, chunk_size=chunk_size)
    n_ref = write_log_stream(res, ref, rig="t", scenario_path=name, chunk_size=chunk_size)
    assert n_bulk == n_ref
    assert _summary(bulk) == _summary(ref)
    for order in (False, True):
        a, b = _messages(bulk, order), _messages(ref, order)
        assert len(a) == len(b) == n_ref
        for x, y in zip(a, b, strict=True):
            assert x == y
    if chunk_size < 1 << 20:
        assert len(_summary(bulk)["chunks"]) > 5


@pytest.mark.parametrize(
    ("name", "slice_ticks"),
    [
        ("jitter_drop", SLICE_TICKS),
        ("planar2r", SLICE_TICKS),
        ("jitter_drop", 1),
        ("delay_hold", 97),
        ("planar2r", 333),
    ],
)
def test_bulk_log_is_byte_identical_to_mcaps_writer(
    results: dict[str, SimResult], tmp_path: Path, name: str, slice_ticks: int
) -> None:
    """Stronger than the reading test: write_bulk lays the file out as mcap's Writer (mcap 1.6) does,
    also when the log is encoded and added in slices of ticks (a chunk then spans several slices; a
    delayed packet is logged in a later slice than it was sent in). Should a new mcap change its
    layout, the test above is the one that must keep passing."""
    res = results[name]
    write_log(res, tmp_path / "bulk.mcap", rig="t", chunk_size=32 << 10, slice_ticks=slice_ticks)
    write_log_stream(res, tmp_path / "stream.mcap", rig="t", chunk_size=32 << 10)
    assert (tmp_path / "bulk.mcap").read_bytes() == (tmp_path / "stream.mcap").read_bytes()


def test_log_holds_the_simulation(results: dict[str, SimResult], tmp_path: Path) -> None:
    """Spot checks against the SimResult: what each topic carries, at which times (docs/design.md §5)."""
    res = results["delay_hold"]
    path = tmp_path / "x.mcap"
    write_log(res, path, rig="t")
    top = topics("t")
    by_topic: dict[str, list[tuple[int, int, int, Any]]] = {}
    for topic, log, pub, seq, msg in _messages(path, log_time_order=True):
        by_topic.setdefault(topic, []).append((log, pub, seq, msg))
    n = len(res.t)
    for name in ("master/wave", "slave/wave", "master/state", "slave/state", "channel/stats"):
        assert len(by_topic[top[name]]) == n
    for k in (0, 1, n // 2, n - 1):
        log, pub, seq, st = by_topic[top["master/state"]][k]
        assert log == pub == round(k * 1e9 / 1000) and seq == k
        assert st["seq"] == k and st["t"] == res.t[k]
        assert st["q"] == res.q_m[k].tolist() and st["tau"] == res.tau_m[k].tolist()
        assert st["f_ext"] == res.f_h[k].tolist() and st["rx_seq"] == res.rx_seq_m[k]
        assert st["rx_age_us"] == (pytest.approx((k - res.rx_seq_m[k]) * 1000.0) if res.rx_seq_m[k] >= 0 else -1.0)
        assert by_topic[top["slave/wave"]][k][3]["wave"] == res.v_s[k].tolist()
        stats = by_topic[top["channel/stats"]][k][3]
        assert stats["energy"] == res.energy[k] and stats["delivered"] == res.delivered[k]
    # The relay's output: the packet made at tick k, L-scaled, logged at its release tick k + d − 1.
    d = round(0.03 * 1000)
    to_slave = by_topic[top["channel/to_slave"]]
    assert len(to_slave) == n - d + 1
    for log, pub, seq, pkt in to_slave[:: max(1, len(to_slave) // 7)]:
        k = pkt["seq"]
        assert pkt["t"] == res.t[k] and pkt["L"] == res.to_slave.factor[k]
        assert pkt["wave"] == (res.to_slave.factor[k] * res.u_m[k]).tolist()
        assert log == pub == round((k + d - 1) * 1e9 / 1000) and seq == k


def test_all_lost_has_no_channel_outputs(results: dict[str, SimResult], tmp_path: Path) -> None:
    write_log(results["all_lost"], tmp_path / "x.mcap", rig="t")
    counts = Counter(m[0] for m in _messages(tmp_path / "x.mcap", log_time_order=False))
    top = topics("t")
    assert top["channel/to_slave"] not in counts and top["channel/to_master"] not in counts
    assert counts[top["master/state"]] == len(results["all_lost"].t)


def test_encode_log_is_in_log_time_order(results: dict[str, SimResult]) -> None:
    batch = encode_log(results["jitter_drop"], "t")
    assert np.all(np.diff(batch.log_time_ns) >= 0)
    assert len(batch.payloads) == batch.channel.shape[0] == batch.log_time_ns.shape[0]


def test_write_bulk_without_messages_matches_logwriter(tmp_path: Path) -> None:
    names = ["teleop/t/master/wave", "teleop/t/channel/stats"]
    empty = np.zeros(0, dtype=np.int64)
    write_bulk(tmp_path / "bulk.mcap", names, empty, empty, empty, [], metadata={"a": "1"})
    with LogWriter(tmp_path / "ref.mcap", metadata={"a": "1"}) as w:
        for t in names:
            w.channel(t)
    assert _summary(tmp_path / "bulk.mcap") == _summary(tmp_path / "ref.mcap")
    assert _messages(tmp_path / "bulk.mcap", True) == []


def test_bulk_writer_batches_do_not_change_the_file(results: dict[str, SimResult], tmp_path: Path) -> None:
    """Any split of a log into batches, empty ones included, gives write_bulk's file byte for byte."""
    batch = encode_log(results["jitter_drop"], "t")
    write_bulk(tmp_path / "one.mcap", batch.topics, batch.channel, batch.log_time_ns, batch.publish_time_ns,
               batch.payloads, chunk_size=8 << 10, metadata={"a": "1"})  # fmt: skip
    rng = np.random.default_rng(3)
    cuts = np.sort(rng.integers(0, len(batch), size=40))
    cuts = np.concatenate(([0], cuts, cuts[:5], [len(batch)]))  # repeated cuts: empty batches
    cuts.sort()
    with BulkWriter(tmp_path / "many.mcap", batch.topics, chunk_size=8 << 10, metadata={"a": "1"}) as w:
        for lo, hi in zip(cuts[:-1].tolist(), cuts[1:].tolist(), strict=True):
            w.add(batch.channel[lo:hi], batch.log_time_ns[lo:hi], batch.publish_time_ns[lo:hi], batch.payloads[lo:hi])
    assert w.count == len(batch)
    assert (tmp_path / "many.mcap").read_bytes() == (tmp_path / "one.mcap").read_bytes()


def test_write_log_rejects_an_empty_slice(results: dict[str, SimResult], tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="slice_ticks"):
        write_log(results["paper_pulse"], tmp_path / "x.mcap", slice_ticks=0)


def test_write_bulk_rejects_mismatched_columns(tmp_path: Path) -> None:
    z1, z2 = np.zeros(1, dtype=np.int64), np.zeros(2, dtype=np.int64)
    (tmp_path / "x.mcap").write_bytes(b"an old log")
    with pytest.raises(ValueError, match="one entry per message"):
        write_bulk(tmp_path / "x.mcap", ["a"], z2, z2, z2, [b"{}"])
    assert (tmp_path / "x.mcap").read_bytes() == b"an old log"  # checked before the file is opened
    with pytest.raises(ValueError, match="outside topics"):
        write_bulk(tmp_path / "x.mcap", ["a"], np.ones(1, dtype=np.int64), z1, z1, [b"{}"])


# ---------------------------------------------------------------- second reader: @mcap/core


@pytest.fixture(scope="module")
def ts_reader(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Directory with read_mcap.mjs and its node_modules: the checked-in one if installed, else a copy
    installed from package-lock.json (npm ci) into a temporary directory."""
    if shutil.which("node") is None:
        pytest.skip("node is not installed (the TypeScript reader needs Node.js >= 18)")
    if (TS_READER / "node_modules" / "@mcap" / "core").is_dir():
        return TS_READER
    if shutil.which("npm") is None:
        pytest.skip("npm is not installed and tests/ts_reader/node_modules is missing")
    d = tmp_path_factory.mktemp("ts_reader")
    for name in ("package.json", "package-lock.json", "read_mcap.mjs"):
        shutil.copy(TS_READER / name, d / name)
    proc = subprocess.Popen(["npm", "ci", "--no-audit", "--no-fund"], cwd=d, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, start_new_session=True)  # fmt: skip
    try:
        out, _ = proc.communicate(timeout=240)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        pytest.skip("npm ci of tests/ts_reader timed out")
    if proc.returncode != 0:
        pytest.skip(f"npm ci of tests/ts_reader failed: {out.decode(errors='replace')[-500:]}")
    return d


def _read_ts(reader_dir: Path, path: Path) -> dict[str, Any]:
    proc = subprocess.Popen(["node", "read_mcap.mjs", str(path)], cwd=reader_dir, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, start_new_session=True)  # fmt: skip
    try:
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, err.decode(errors="replace")
    result: dict[str, Any] = json.loads(out)
    return result


def _digest_update(h: Any, topic: str, log: int, pub: int, seq: int, data: bytes) -> None:
    h.update(f"{topic}\n{log}\n{pub}\n{seq}\n{len(data)}\n".encode())
    h.update(data)


@pytest.mark.live
@pytest.mark.parametrize(("name", "chunk_size"), [("jitter_drop", 32 << 10), ("planar2r", 4 << 20)])
def test_typescript_reader_agrees(
    results: dict[str, SimResult], ts_reader: Path, tmp_path: Path, name: str, chunk_size: int
) -> None:
    """@mcap/core reads the bulk writer's file (indexed and streaming, CRCs checked) exactly as mcap's
    Python reader does: summary, per-topic counts, first and last messages, and digests of every
    message (per topic through the indexes, all of them in file order)."""
    path = tmp_path / "x.mcap"
    write_log(results[name], path, rig="t", scenario_path=name, chunk_size=chunk_size)
    ts = _read_ts(ts_reader, path)

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        file_order = hashlib.sha256()
        per_topic: dict[str, Any] = {}
        firsts: dict[str, Any] = {}
        lasts: dict[str, Any] = {}
        counts: Counter[str] = Counter()
        for _s, ch, m in reader.iter_messages(log_time_order=False):
            _digest_update(file_order, ch.topic, m.log_time, m.publish_time, m.sequence, m.data)
            if ch.topic not in per_topic:
                per_topic[ch.topic] = hashlib.sha256()
                firsts[ch.topic] = m
            _digest_update(per_topic[ch.topic], ch.topic, m.log_time, m.publish_time, m.sequence, m.data)
            lasts[ch.topic] = m
            counts[ch.topic] += 1

    st = summary.statistics
    assert ts["header"] == {"profile": "teleop", "library": "teleop"}
    assert ts["statistics"]["message_count"] == str(st.message_count)
    assert ts["statistics"]["chunk_count"] == st.chunk_count == ts["chunk_indexes"] == len(summary.chunk_indexes)
    assert ts["statistics"]["message_start_time"] == str(st.message_start_time)
    assert ts["statistics"]["message_end_time"] == str(st.message_end_time)
    assert ts["statistics"]["channel_message_counts"] == {
        summary.channels[i].topic: str(c) for i, c in st.channel_message_counts.items()
    }
    assert [(c["id"], c["topic"], c["message_encoding"], c["schema_name"]) for c in ts["channels"]] == [
        (c.id, c.topic, c.message_encoding, summary.schemas[c.schema_id].name) for c in summary.channels.values()
    ]
    meta = {"source": "teleop sim", "scenario": name, "rig": "t", "rate_hz": "1000.0", "receiver_rules": "lockstep"}
    assert ts["metadata"] == [{"name": "teleop", "metadata": meta}]
    assert ts["stream"]["done"] and ts["stream"]["messages"] == st.message_count
    assert ts["stream"]["digest"] == file_order.hexdigest()
    assert {t: v["count"] for t, v in ts["topics"].items()} == dict(counts)
    for topic, v in ts["topics"].items():
        assert v["digest"] == per_topic[topic].hexdigest(), topic
        for key, m in (("first", firsts[topic]), ("last", lasts[topic])):
            assert v[key]["log_time"] == str(m.log_time) and v[key]["publish_time"] == str(m.publish_time)
            assert v[key]["sequence"] == m.sequence and v[key]["data"] == json.loads(m.data)
