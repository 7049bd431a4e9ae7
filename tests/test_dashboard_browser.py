"""The dashboard in a real headless Chromium against a real rig (``teleop up --no-dashboard``) on loopback.

One rig, one dashboard and one page serve every test of the module (they share ~30 s of start-up):

- before the rig exists the page says "waiting for rig …"; it picks the rig up when it appears;
- the 3D canvas renders (not blank) and changes; the force-pulse button moves the master;
- the α/T slider, moved with the mouse on the page, changes what the relay does (drop counts);
- dragging the hand gizmo with the mouse moves the master (and the slave follows);
- a rig that stops is shown as stopped, then picked up again when it comes back; the recorder's log
  holds the operator messages the page sent;
- at 1 kHz, during a hand drag through a lossy channel, the four charts are drawn with labelled axes
  whose tick values say what they are (no "0, 0"), and the status figures carry their units.

The last test's screenshot is the README picture: it is written to ``$TELEOP_DASHBOARD_SCREENSHOT`` (that
is how ``docs/img/dashboard.png`` is made) only if the page reads healthy when it is taken — both sites
at 1000 Hz, late p99 under 1 ms, watchdogs "peer ok", no "peer gone" event in this run. The machine is
shared, so the test waits up to HEALTHY_WAIT_S for that; if it never comes the picture is not replaced,
and the test fails only when a picture was asked for (a normal run does not judge the machine's speed).
It always goes to the test's tmp directory.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import shutil
import signal
import tempfile
import textwrap
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.live_util import Proc, Rig, endpoint, payloads, read_log, rig_name, wait_until

CHROMIUM = Path("/usr/bin/chromium")
pytestmark = [
    pytest.mark.live,
    pytest.mark.rig,
    pytest.mark.browser,
    pytest.mark.skipif(
        not CHROMIUM.exists(),
        reason="needs Debian's chromium at /usr/bin/chromium (scripts/setup.sh --dev installs it)",
    ),
]

# Known to work here as root, with no network (docs/library-notes.md, Viser): software GL, and nothing that calls out.
CHROMIUM_ARGS = [
    "--headless=new",
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-default-apps",
    "--mute-audio",
]
VIEWPORT: Any = {"width": 1440, "height": 900}

# 250 Hz keeps a rig + dashboard + software-rendering browser inside a loaded 2-core machine. The
# channel drops packets (apply = drop) in a 1 s period, with α/T = 0 until the page's slider moves.
SCENARIO = """\
    title = "dashboard browser test"
    [run]
    rate_hz = 250
    [robot]
    model = "mass"
    mass = 1.0
    [master]
    q0 = [0.0]
    [slave]
    q0 = [0.0]
    [control]
    b = 1.2
    lam = 1.0
    [operator]
    kind = "none"
    handle_stiffness = 20.0
    handle_damping = 4.0
    [environment]
    kind = "msd"
    damping = 1.0
    stiffness = 2.0
    [channel.loss]
    model = "pulse"
    apply = "drop"
    period_s = 1.0
    rate = 0.0
"""
# The README picture: the same rig at 1 kHz, losing 20 % of the packets in 0.2 s windows every second.
# In ``scale`` mode (a lost packet arrives as a zero wave): dropped packets would trip the sites' 50 ms
# watchdog in every window, and a list of "peer gone" events is not what a healthy rig looks like.
SCENARIO_1KHZ = (
    SCENARIO.replace("rate_hz = 250", "rate_hz = 1000")
    .replace('apply = "drop"', 'apply = "scale"')
    .replace("rate = 0.0", "rate = 0.2")
)
assert SCENARIO_1KHZ.count("1000") == SCENARIO_1KHZ.count('"scale"') == SCENARIO_1KHZ.count("rate = 0.2") == 1
HEALTHY_WAIT_S = 60.0


class Observer:
    """The test's own view of the bus (a separate zenoh session): newest states, stats, settings, events."""

    def __init__(self, router: str, rig: str) -> None:
        import argparse

        from teleop.shared.runtime.session import BusSettings, open_session

        ns = argparse.Namespace(rig=rig, mode="peer", connect=[router], listen=[], zenoh_config=None)
        self.session = open_session(BusSettings.of(ns))
        self.lock = threading.Lock()
        self.latest: dict[str, dict[str, Any]] = {}
        self.events: list[dict[str, Any]] = []
        self.subs = [
            self.session.declare_subscriber(f"teleop/{rig}/{name}", self._cb(name))
            for name in ("master/state", "slave/state", "channel/stats", "channel/settings")
        ]
        self.subs.append(self.session.declare_subscriber(f"teleop/{rig}/events", self._on_event))

    def _cb(self, name: str) -> Any:
        def on(sample: Any) -> None:
            d = json.loads(sample.payload.to_bytes())
            with self.lock:
                self.latest[name] = d

        return on

    def _on_event(self, sample: Any) -> None:
        d = json.loads(sample.payload.to_bytes())
        with self.lock:
            self.events.append(d)

    def get(self, name: str) -> dict[str, Any] | None:
        with self.lock:
            return self.latest.get(name)

    def q(self, site: str) -> float:
        st = self.get(f"{site}/state")
        return float("nan") if st is None else float(st["q"][0])

    def operator_events(self, kind: str) -> list[dict[str, Any]]:
        with self.lock:
            return [
                e
                for e in self.events
                if e.get("source") == "master"
                and e.get("event") == "operator"
                and (e.get("detail") or {}).get("kind") == kind
            ]

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()


@dataclass
class Bench:
    tmp: Path
    rig: str
    router: str
    scenario: Path
    log: Path
    url: str
    procs: Rig
    dashboard: Proc
    page: Any
    obs: Observer
    up: Proc | None = None
    up_scenario: Path | None = None
    saw_waiting: bool = False
    notes: list[str] = field(default_factory=list)

    def scenario_1khz(self) -> Path:
        """The README picture's scenario (``SCENARIO_1KHZ``), written next to the bench's scenario."""
        path = self.tmp / "scenario_1khz.toml"
        if not path.exists():
            path.write_text(textwrap.dedent(SCENARIO_1KHZ))
        return path

    def start_up(self, log: Path, scenario: Path | None = None) -> Proc:
        self.up_scenario = scenario or self.scenario
        self.up = self.procs.start(
            "up",
            "up",
            str(scenario or self.scenario),
            "--no-dashboard",
            "--rig",
            self.rig,
            "--router-listen",
            self.router,
            "--log",
            str(log),
        )
        return self.up


def _page_text(page: Any) -> str:
    return str(page.evaluate("() => document.body.innerText"))


def _wait_text(page: Any, text: str, timeout_s: float) -> None:
    page.wait_for_function("t => document.body.innerText.includes(t)", arg=text, timeout=timeout_s * 1000, polling=200)


def _canvas_index(page: Any) -> int:
    """The three.js canvas: the largest drawing buffer (uPlot draws into small canvases; viser also keeps
    an empty 0×0 overlay canvas the size of the viewport)."""
    return int(
        page.evaluate(
            """() => { let best = 0, idx = -1;
              document.querySelectorAll('canvas').forEach((c, i) => {
                if (c.width * c.height > best) { best = c.width * c.height; idx = i; }
              }); return idx; }"""
        )
    )


def _canvas_pixels(page: Any) -> np.ndarray:
    import matplotlib.image as mpimg

    box = page.locator("canvas").nth(_canvas_index(page)).bounding_box()
    assert box is not None
    # A clipped page screenshot: an element screenshot waits for the canvas to be "stable", which a
    # canvas redrawn 30 times a second on a loaded machine may never be.
    png = page.screenshot(clip=box, timeout=60_000)
    return np.asarray(mpimg.imread(io.BytesIO(png), format="png"))[..., :3]


def _not_blank(img: np.ndarray) -> bool:
    """Rendered geometry: several distinct colours and real contrast, not one flat fill."""
    flat = (img.reshape(-1, 3) * 255).astype(np.uint8)
    n_colors = len(np.unique(flat[:: max(1, len(flat) // 50000)], axis=0))
    return n_colors > 50 and float(img.std()) > 0.02


def _project(p: np.ndarray, box: dict[str, float]) -> tuple[float, float]:
    """World point → page pixel for the dashboard's initial camera (teleop.dashboard.scene.CAMERA_MASS)."""
    from teleop.dashboard.scene import CAMERA_FOV_DEG, CAMERA_MASS

    cam, look = (np.asarray(v, dtype=np.float64) for v in CAMERA_MASS)
    fwd = (look - cam) / np.linalg.norm(look - cam)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    d = p - cam
    th = math.tan(math.radians(CAMERA_FOV_DEG) / 2)
    xn = float(d @ right) / (float(d @ fwd) * th * box["width"] / box["height"])
    yn = float(d @ up) / (float(d @ fwd) * th)
    return box["x"] + (xn + 1) / 2 * box["width"], box["y"] + (1 - yn) / 2 * box["height"]


def _dismiss_notifications(page: Any) -> None:
    """Close viser's "software WebGL" toast so the screenshot shows the scene."""
    from playwright.sync_api import Error as PlaywrightError

    for btn in page.locator(".mantine-Notification-closeButton").all():
        with contextlib.suppress(PlaywrightError):  # a toast that went away by itself
            btn.click(timeout=5000)


@pytest.fixture(scope="module")
def bench() -> Iterator[Bench]:
    from playwright.sync_api import sync_playwright

    from teleop.shared.runtime.ports import free_port

    tmp = Path(tempfile.mkdtemp(prefix="teleop-dash-"))
    scenario = tmp / "scenario.toml"
    scenario.write_text(textwrap.dedent(SCENARIO))
    rig, router, port = rig_name("dash"), endpoint(), free_port()
    procs = Rig(tmp)
    obs: Observer | None = None
    try:
        dash = procs.start(
            "dashboard",
            "dashboard",
            "--rig",
            rig,
            "--connect",
            router,
            "--port",
            str(port),
            "--scenario",
            str(scenario),
        )
        url = f"http://127.0.0.1:{port}"
        wait_until(lambda: "teleop dashboard: rig" in dash.stderr() or not dash.alive(), 60, "the dashboard's URL")
        assert dash.alive(), dash.stderr()
        assert url in dash.stderr(), dash.stderr()
        obs = Observer(router, rig)
        with sync_playwright() as pw:
            ctx = pw.chromium.launch_persistent_context(
                str(tmp / "chromium-profile"),
                executable_path=str(CHROMIUM),
                headless=True,
                args=CHROMIUM_ARGS,
                viewport=VIEWPORT,
            )
            try:
                page = ctx.new_page()
                page.set_default_timeout(60_000)  # a software-rendered page on a loaded machine is slow
                page.goto(url)
                b = Bench(tmp, rig, router, scenario, tmp / "live.mcap", url, procs, dash, page, obs)
                _wait_text(page, "waiting for rig", 30)
                b.saw_waiting = True
                b.start_up(b.log)
                _wait_text(page, "● live", 90)
                wait_until(lambda: obs is not None and obs.get("master/state") is not None, 30, "the master's state")
                _dismiss_notifications(page)
                yield b
            finally:
                ctx.close()
    finally:
        if obs is not None:
            obs.close()
        procs.close()
        shutil.rmtree(tmp, ignore_errors=True)


def test_waits_for_the_rig_then_picks_it_up(bench: Bench) -> None:
    assert bench.saw_waiting
    text = _page_text(bench.page)
    assert "● live" in text
    assert "master ✓" in text and "slave ✓" in text and "channel ✓" in text, text


def test_canvas_renders_and_the_pulse_button_moves_the_master(bench: Bench) -> None:
    page, obs = bench.page, bench.obs
    a = _canvas_pixels(page)
    assert _not_blank(a), "the 3D canvas is blank"
    q0 = obs.q("master")
    amp = page.get_by_label("pulse force (N)")
    amp.fill("3")
    amp.press("Enter")
    page.get_by_role("button", name="Force pulse on master").click()
    wait_until(lambda: abs(obs.q("master") - q0) > 0.05, 10, "the pulse to move the master")
    time.sleep(0.5)  # a few frames at 30 Hz
    b = _canvas_pixels(page)
    assert _not_blank(b)
    changed = float(np.mean(np.any(np.abs(a - b) > 0.05, axis=-1)))
    assert changed > 0.001, f"the canvas did not change ({changed:.5f} of pixels)"
    wait_until(lambda: bool(obs.operator_events("pulse")), 5, "the master's operator event")
    detail = obs.operator_events("pulse")[-1]["detail"]
    assert detail["amplitude"] == [3.0], detail


def test_alpha_slider_changes_the_relays_drops(bench: Bench) -> None:
    page, obs = bench.page, bench.obs
    st0 = obs.get("channel/stats")
    assert st0 is not None
    time.sleep(1.2)  # more than one loss period at α/T = 0
    st1 = obs.get("channel/stats")
    assert st1 is not None and st1["dropped"] == st0["dropped"], "drops before the slider moved"
    thumb = page.locator("[role=slider][aria-valuemax='0.5']")
    track = thumb.locator("xpath=ancestor::div[contains(@class, 'mantine-Slider-root')]")
    box = track.bounding_box()
    assert box is not None
    page.mouse.click(box["x"] + 0.4 * box["width"], box["y"] + box["height"] / 2)  # α/T ≈ 0.2

    def rate() -> float:
        s = obs.get("channel/settings")
        return float(s["loss"]["rate"]) if s is not None else 0.0

    wait_until(lambda: 0.1 < rate() < 0.3, 10, "the relay to take the new α/T")
    d0 = obs.get("channel/stats")["dropped"]  # type: ignore[index]
    wait_until(lambda: obs.get("channel/stats")["dropped"] > d0 + 10, 10, "the relay to drop packets")  # type: ignore[index]
    _wait_text(page, "relay: applied ✓", 30)  # the page repaints slowly on a loaded 2-core machine


@contextlib.contextmanager
def _dragging_hand(bench: Bench) -> Iterator[None]:
    """Reset the rig, grab the hand gizmo with the mouse and pull it 0.8 m to +x; held until the block
    ends, then let go."""
    from teleop.dashboard.scene import HAND_ABOVE_CART, HAND_SCALE
    from teleop.shared.core.scene_style import Z_M

    page, obs = bench.page, bench.obs
    page.get_by_role("button", name="Reset rig").click()

    def at_rest() -> bool:
        st = obs.get("master/state")
        return st is not None and abs(st["q"][0]) < 0.01 and abs(st["qd"][0]) < 0.01

    wait_until(at_rest, 15, "the master at rest after reset")
    time.sleep(0.5)  # the dashboard parks the hand on the master
    box = page.locator("canvas").nth(_canvas_index(page)).bounding_box()
    assert box is not None
    hand = np.array([obs.q("master"), 0.0, Z_M + HAND_ABOVE_CART])
    grab = hand + np.array([0.9 * HAND_SCALE, 0.0, 0.0])  # the x arrow's cone
    start, end = _project(grab, box), _project(grab + np.array([0.8, 0.0, 0.0]), box)
    page.mouse.move(*start)
    page.mouse.down()
    try:
        for i in range(1, 16):
            f = i / 15
            page.mouse.move(start[0] + f * (end[0] - start[0]), start[1] + f * (end[1] - start[1]))
            time.sleep(0.03)
        yield
    finally:
        page.mouse.up()


def test_dragging_the_hand_moves_the_master(bench: Bench) -> None:
    obs = bench.obs
    with _dragging_hand(bench):
        wait_until(lambda: obs.q("master") > 0.25, 10, "the hand to pull the master")
        wait_until(lambda: obs.q("slave") > 0.1, 10, "the slave to follow through the lossy channel")
    # The master applied the hand and logged it; letting go sends active = false.
    wait_until(
        lambda: any(e["detail"].get("active") is False for e in obs.operator_events("handle")),
        5,
        "the master's event for letting go of the hand",
    )
    assert any(e["detail"].get("active") is True for e in obs.operator_events("handle"))


def test_stopped_rig_is_shown_stopped_then_picked_up_again(bench: Bench) -> None:
    page = bench.page
    assert bench.up is not None
    rc = bench.up.stop(signal.SIGINT, timeout_s=60)
    assert rc == 0, bench.procs.stderr()
    _wait_text(page, "⏹ stopped", 15)
    assert "● live" not in _page_text(page)
    log = read_log(bench.log)
    ops = payloads(log, f"teleop/{bench.rig}/operator")
    kinds = {m.get("kind") for m in ops}
    assert {"pulse", "handle", "reset"} <= kinds, kinds
    sets = payloads(log, f"teleop/{bench.rig}/channel/set")
    assert any("rate" in m for m in sets), sets
    # Picked up again: the rig of the next test (the 1 kHz one), so that it need not be started twice.
    bench.start_up(bench.tmp / "live_1khz.mcap", bench.scenario_1khz())
    _wait_text(page, "● live", 90)
    assert bench.dashboard.alive()


# --- the figures the page shows --------------------------------------------------------------------

_DURATION = r"(–|[0-9.]+ (?:µs|ms))"


def _hz(cell: str) -> float | None:
    return None if cell == "–" else float(cell.split()[0])


def _to_us(cell: str) -> float | None:
    """A duration cell of the status table (teleop.dashboard.app._duration) in µs; None for "–"."""
    if cell == "–":
        return None
    value, unit = cell.split()
    return float(value) * (1000.0 if unit == "ms" else 1.0)


@dataclass
class Figures:
    """What the status panel says about the two sites (master, slave)."""

    rate_hz: tuple[float | None, float | None]
    late_p99_us: tuple[float | None, float | None]
    wave_age_us: tuple[float | None, float | None]
    watchdog: tuple[str, str]
    peer_gone: bool

    def unhealthy(self, rate_hz: float) -> list[str]:
        """Why this does not read as a healthy rig at ``rate_hz`` (empty: it does)."""
        why = []
        for site, r, late, dog in zip(("master", "slave"), self.rate_hz, self.late_p99_us, self.watchdog, strict=True):
            if r is None or abs(r - rate_hz) > 0.02 * rate_hz:
                why.append(f"{site} loop rate {r} Hz")
            if late is None or late >= 1000.0:
                why.append(f"{site} late p99 {late} µs")
            if dog != "peer ok":
                why.append(f"{site} watchdog {dog!r}")
        if self.peer_gone:
            why.append("a 'peer gone' event")
        return why


def _figures(page: Any) -> Figures:
    """Read the status table from the page's text; fails if a row is missing or a cell has no unit."""
    import re

    text = _page_text(page)

    def row(label: str, cell: str) -> tuple[str, str]:
        m = re.search(rf"{re.escape(label)}\s+{cell}\s+{cell}", text)
        assert m is not None, f"no {label!r} row with units in:\n{text}"
        return m.group(1), m.group(2)

    rate = row("loop rate", r"(–|[0-9]+ Hz)")
    late = row("late p99 ¹", _DURATION)
    age = row("wave age p50 ²", _DURATION)
    dog = row("watchdog", r"(peer ok|peer gone|silent|–)")
    assert "how late a tick started after its deadline" in text and "how old the peer's wave was" in text, text
    assert "relay → dashboard" not in text, text  # the dashboard's own scheduling, not the rig's
    return Figures(
        rate_hz=(_hz(rate[0]), _hz(rate[1])),
        late_p99_us=(_to_us(late[0]), _to_us(late[1])),
        wave_age_us=(_to_us(age[0]), _to_us(age[1])),
        watchdog=dog,
        peer_gone=re.search(r"t=[-0-9.]+ \S+: peer gone", text) is not None,  # the events list
    )


def _charts(page: Any) -> list[dict[str, Any]]:
    """Each uPlot chart on the page (viser's test point): title, samples, and per axis its label, the
    tick positions and the tick values uPlot drew."""
    return list(
        page.evaluate(
            """() => Object.values(window.__viserTestpoints?.uplots ?? {}).map(({chart}) => ({
                title: chart.root.querySelector('.u-title')?.textContent ?? '',
                n: chart.data[0].length,
                axes: chart.axes.map(a => ({label: a.label ?? null, splits: a._splits ?? [], values: a._values ?? []})),
            }))"""
        )
    )


def _charts_readable(charts: list[dict[str, Any]]) -> list[str]:
    """What is wrong with the charts' axes (empty: nothing): each of the four has data, axes labelled
    (with a unit where there is one) and at least two y ticks whose printed values are distinct and are
    the tick positions (a value rounded to "0" is not)."""
    bad = []
    if len(charts) != 4:
        return [f"{len(charts)} charts"]
    for c in charts:
        x_axis, y_axis = c["axes"][0], c["axes"][1]
        if c["n"] < 30:
            bad.append(f"{c['title']}: {c['n']} samples")
        if x_axis["label"] != "rig time t (s)" or not y_axis["label"]:
            bad.append(f"{c['title']}: axis labels {x_axis['label']!r}, {y_axis['label']!r}")
        if not c["title"].startswith("loss") and "(" not in (y_axis["label"] or ""):
            bad.append(f"{c['title']}: no unit on {y_axis['label']!r}")
        vals = [v.replace("−", "-").replace(",", "") for v in y_axis["values"]]
        if len(vals) < 2 or len(set(vals)) != len(vals):
            bad.append(f"{c['title']}: y ticks {y_axis['values']}")
        elif any(abs(float(v) - s) > 1e-9 for v, s in zip(vals, y_axis["splits"], strict=True)):
            bad.append(f"{c['title']}: y ticks {y_axis['values']} at {y_axis['splits']}")
    return bad


def test_healthy_1khz_run_has_readable_charts_and_figures(bench: Bench) -> None:
    """The rig again at 1 kHz with 20 % drop loss; a hand drag. The charts are drawn with readable
    axes, the status figures have units; the picture is the README's when the page reads healthy
    (module docstring)."""
    page, obs = bench.page, bench.obs
    scenario = bench.scenario_1khz()
    running = bench.up is not None and bench.up.alive()
    if not running or bench.up_scenario != scenario:  # (the previous test leaves this rig running)
        if bench.up is not None and running:
            assert bench.up.stop(signal.SIGINT, timeout_s=60) == 0, bench.procs.stderr()
            _wait_text(page, "⏹ stopped", 15)
        bench.start_up(bench.tmp / "live_1khz.mcap", scenario)
    _wait_text(page, "● live", 90)
    wait_until(lambda: "one tick is 1.00 ms" in _page_text(page), 30, "the page to take the 1 kHz epoch", 0.5)
    dest = os.environ.get("TELEOP_DASHBOARD_SCREENSHOT")
    with _dragging_hand(bench):
        wait_until(lambda: obs.q("master") > 0.25, 10, "the hand to pull the master")
        wait_until(lambda: obs.q("slave") > 0.1, 10, "the slave to follow through the lossy channel")
        deadline = time.monotonic() + HEALTHY_WAIT_S
        while True:
            time.sleep(1.0)  # the charts scroll on; the status panel repaints at 2 Hz
            figures = _figures(page)
            unhealthy = figures.unhealthy(1000.0)
            charts_bad = _charts_readable(_charts(page))
            # Healthy is waited for only for the README's picture; the charts are judged either way.
            if (not charts_bad and (not unhealthy or not dest)) or time.monotonic() > deadline:
                break
        shot = bench.tmp / "dashboard.png"
        page.screenshot(path=str(shot))
    assert not charts_bad, charts_bad
    if unhealthy:
        msg = f"the page did not read healthy within {HEALTHY_WAIT_S:.0f} s: {', '.join(unhealthy)}"
        assert not dest, f"{msg}; {dest} was not replaced (a loaded machine? run again)"
        print(f"note: {msg} (the machine is shared; not judged without TELEOP_DASHBOARD_SCREENSHOT)")
    elif dest:
        Path(dest).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(shot, dest)
