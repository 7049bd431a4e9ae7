"""``teleop dashboard``: a Viser page that watches one rig on the bus and drives it through the
contract's two input topics (``channel/set``, ``operator``).

One thread does all the work at ``scene_hz`` (30 Hz): drain the subscriptions (:class:`RigView`),
move the scene, add one chart sample; every few frames it re-sends the charts and the status panel.
GUI callbacks run on viser's thread pool and only publish. Nothing here runs inside a control loop.

With ``--operator-hash`` the controls are per browser connection and locked until it gives the
operator's password (dashboard/access.py); without it, one set of controls serves every page.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from teleop.dashboard.access import OperatorAccess
from teleop.dashboard.bus_view import RigView, SiteView
from teleop.dashboard.charts import Charts
from teleop.dashboard.controls import Controls
from teleop.dashboard.model import RigInfo, loss_level
from teleop.dashboard.scene import Frame, RigScene
from teleop.shared.core.numbers import finite_float

if TYPE_CHECKING:
    from teleop.shared.runtime.linkwatch import LinkWatch

__all__ = ["Dashboard", "run"]


def _fmt(v: float | None, spec: str = ".0f", unit: str = "") -> str:
    return "–" if v is None else f"{v:{spec}}{unit}"


class Dashboard:
    def __init__(
        self,
        server: Any,
        view: RigView,
        scene_hz: float = 30.0,
        chart_hz: float = 2.0,
        status_hz: float = 2.0,
        window_s: float = 15.0,
        link: LinkWatch | None = None,
        operator_hash: str | None = None,
    ) -> None:
        self.server = server
        self.view = view
        self.link = link
        self.scene_hz = scene_hz
        self.chart_every = max(1, round(scene_hz / chart_hz))
        self.status_every = max(1, round(scene_hz / status_hz))
        self.window_s = window_s
        self.frames = 0
        self._loss = 0.0
        self._lossy_until = 0.0

        gui = server.gui
        gui.configure_theme(control_width="large", show_share_button=False, brand_color=(50, 120, 220))
        gui.main_panel.dock_right()
        gui.main_panel.set_width(350)
        self.status_md = gui.add_markdown("**waiting for rig …**")
        self.controls: Controls | OperatorAccess
        if operator_hash is None:
            self.controls = Controls(server, view.publish, view.info.n_task, view.info.limits)
        else:
            self.controls = OperatorAccess(
                server,
                view.publish,
                operator_hash,
                lambda owner, publish: Controls(owner, publish, view.info.n_task, view.info.limits),
                view.info.n_task,
            )
        self.scene = RigScene(server, self._hand)
        server.on_client_disconnect(self._on_disconnect)
        self.charts_panel = gui.add_panel()
        self.charts_panel.dock_left()
        self.charts_panel.set_width(420)
        self.charts_tab = self.charts_panel.add_tab("Live charts")
        self.charts: Charts | None = None
        self._built_for: RigInfo | None = None

    def _hand(self, phase: str, target: list[float], client: Any) -> bool | None:
        if isinstance(self.controls, OperatorAccess):
            return self.controls.hand(phase, target, client)
        self.controls.hand(phase, target)
        return None

    def _on_disconnect(self, _client: Any) -> None:
        if self.scene.hand_dragging:
            self.scene.hand_dragging = False
            if isinstance(self.controls, Controls):
                self.controls.release_hand()  # OperatorAccess lets go of the one it closes itself

    def _rebuild(self) -> None:
        info = self.view.info
        self.scene.build(info)
        self.controls.n_task = info.n_task
        unit = "m" if info.model == "mass" else "rad"  # the cart moves, the arm's joints turn
        if self.charts is None or self.charts.n != info.n_joints or self.charts.unit != unit:
            if self.charts is not None:
                self.charts.remove()
            with self.charts_tab:
                self.charts = Charts(self.server, info.n_joints, self.window_s, unit=unit)
        else:
            self.charts.clear()
        self._built_for = info

    def step(self, now: float) -> None:
        """One frame: poll the bus, update the scene, add a chart sample."""
        v = self.view
        v.poll(now)
        status = v.status(now)
        if v.run_changed or (self._built_for is None and status != "waiting") or self._built_for != v.info:
            v.run_changed = False
            self._rebuild()
        d_delivered, d_dropped = v.take_frame_stats()
        st = v.stats
        level = st.L if st is not None else 1.0
        level_m = st.L_to_master if st is not None else 1.0
        self._loss = loss_level(d_delivered, d_dropped, level, level_m) if status == "live" else 0.0
        if self._loss > 0.05:
            self._lossy_until = now + 0.25  # keep the flash visible for short losses
        m, s = v.master.latest, v.slave.latest
        q_m = np.asarray(m.q) if m is not None else None
        q_s = np.asarray(s.q) if s is not None else None
        ghost = v.ghost_q()
        frame = Frame(
            status=status,
            q_m=q_m,
            q_s=q_s,
            ghost=ghost,
            f_h=np.asarray(m.f_ext) if m is not None else None,
            f_e=np.asarray(s.f_ext) if s is not None else None,
            loss=max(self._loss, 1.0 if now < self._lossy_until else 0.0),
            now=now,
        )
        with self.server.atomic():
            self.scene.update(frame)
        if (
            self.charts is not None
            and status == "live"
            and q_m is not None
            and q_s is not None
            and len(q_m) == len(q_s) == self.charts.n
        ):
            t = max(m.t if m is not None else 0.0, st.t if st is not None else 0.0)
            self.charts.add(
                t,
                q_m,
                q_s,
                ghost,
                level,
                level_m,
                self._loss > 0.05,
                st.energy if st is not None else 0.0,
                st.generated if st is not None else 0.0,
            )
        self.frames += 1
        if self.charts is not None and self.frames % self.chart_every == 0 and status == "live":
            self.charts.send()
        if self.frames % self.status_every == 0:
            self.status_md.content = self.status_text(status, now)
            if v.settings is not None:
                self.controls.mirror(v.settings)
            if v.replies:
                self.controls.answer(v.replies)

    def status_text(self, status: str, now: float) -> str:
        v = self.view
        alive = v.alive
        if status == "waiting":
            head = f"**rig `{v.rig}`: waiting for rig …**"
            why = self.link.unlinked() if self.link is not None else None
            if why:  # a wrong --connect would otherwise look like a rig that is not running
                head += f"\n\n⚠ {why} (still trying)"
        elif status == "stopped":
            head = f"**rig `{v.rig}`: ⏹ stopped** (no data for {now - v.last_data:.0f} s)"
        else:
            head = f"**rig `{v.rig}`: ● live**"
        lines = [head, ""]
        if status != "waiting":
            sites = (v.master, v.slave)

            def row(label: str, cells: list[str]) -> str:
                return f"| {label} | " + " | ".join(cells) + " |"

            lines += [
                "| | master | slave |",
                "|---|---|---|",
                row("loop rate", [_fmt(x.loop_rate_hz(), ".0f", " Hz") if x.fresh(now) else "–" for x in sites]),
                row("late p99 ¹", [_duration(x.late_us.p(99)) for x in sites]),
                row("wave age p50 ²", [_duration(x.rx_age_us.p(50)) for x in sites]),
                row("watchdog", [_watchdog(x) if x.fresh(now) else "**silent**" for x in sites]),
                "",
                f"_¹ how late a tick started after its deadline, over the last {v.master.late_us.size:,} states "
                f"(one tick is {_duration(1e6 / v.info.rate_hz)}) · ² how old the peer's wave was when a tick "
                "used it: channel delay + transport, in whole ticks_",
                "",
            ]
            if v.mismatched is not None and now - v.mismatched[1] < 2.0:
                lines += [
                    f"**states of a {v.mismatched[0]}-joint robot are not drawn**: the scenario has "
                    f"{v.info.n_joints} (wrong --scenario?)",
                    "",
                ]
            st = v.stats
            if st is not None:
                lines.append(
                    f"**relay** (waves, both ways) delivered {st.delivered:,}, dropped {st.dropped:,}, "
                    f"lost {st.lost:,} (dropped + passed at L = 0) · "
                    f"L {st.L:.2f} → slave, {st.L_to_master:.2f} → master · held by the delay {st.in_flight}"
                )
                lines.append("")
            loss_txt = _settings_text(v.settings, st)
            if loss_txt:
                lines += [f"**loss** {loss_txt}", ""]
        lines.append(f"**recorder** {_recorder_text(v.recorder, 'recorder' in alive)}")
        lines.append("")
        roles = ("master", "slave", "channel", "recorder")
        lines.append("**processes** " + " · ".join(f"{r} {'✓' if r in alive else '✗'}" for r in roles))
        if v.info.source != "scenario":
            lines += ["", f"_geometry {v.info.source} (pass --scenario for the real one)_"]
        shown = list(v.events)
        if shown:
            lines += ["", "**events**"]
            lines += [
                f"- t={float(e['t']):.1f} {e.get('source', '')}: {e.get('event', '')} {e.get('detail') or ''}"
                for e in shown[-3:]
            ]  # t checked when the event came in
        return "\n".join(lines)


def _duration(us: float | None) -> str:
    """A time in µs as the page shows it: µs below 1 ms, ms with three significant digits above
    (``0.3 µs``, ``42 µs``, ``1.25 ms``, ``27.0 ms``, ``512 ms``); ``–`` for none."""
    if us is None:
        return "–"
    if abs(us) < 9.95:
        return f"{us:.1f} µs"
    if abs(us) < 999.5:
        return f"{us:.0f} µs"
    ms = us / 1000.0
    return f"{ms:.2f} ms" if abs(ms) < 9.995 else f"{ms:.1f} ms" if abs(ms) < 99.95 else f"{ms:.0f} ms"


def _watchdog(site: SiteView) -> str:
    st = site.latest
    if st is None:
        return "–"
    return "peer ok" if st.peer == "ok" else f"**peer {st.peer}**"


def _settings_text(settings: dict[str, Any] | None, stats: Any) -> str:
    if settings is not None and isinstance(settings.get("loss"), dict):
        loss = settings["loss"]
        delay = settings.get("delay_s", 0.0)
    elif stats is not None and stats.model:
        loss = {"model": stats.model, "apply": stats.apply, "rate": stats.rate, "period_s": stats.period_s}
        delay = stats.delay_s
    else:
        return ""
    delay_f = finite_float(delay)
    txt = (
        f"{loss.get('model', '?')} / {loss.get('apply', '?')}, α/T {_fmt(finite_float(loss.get('rate')), 'g')}, "
        f"T {_fmt(finite_float(loss.get('period_s')), 'g')} s, "
        f"delay {_fmt(None if delay_f is None else 1000 * delay_f, 'g')} ms"
    )
    return txt


def _recorder_text(rec: dict[str, Any] | None, alive: bool) -> str:
    """From ``recorder/status`` (1 Hz: path, writing, messages) and the ``alive/recorder`` token."""
    err = rec.get("error") if rec else None
    failed = f"; **failed: {err}**" if isinstance(err, str) and err else ""  # e.g. the disk is full
    if not alive:
        return "not running" + (f" (last file `{rec.get('path', '?')}`{failed})" if rec else "")
    if not rec:
        return "running (no status received yet)"
    state = "writing" if rec.get("writing", True) else "not writing"
    n = rec.get("messages")
    return f"{state} `{rec.get('path', '?')}`" + (f" ({n:,} messages)" if isinstance(n, int) else "") + failed


def check_host(host: str) -> None:
    """UserError unless ``host`` names an address of this machine (one the HTTP server can bind)."""
    import socket

    from teleop.shared.core.errors import UserError

    try:
        infos = socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError) as e:
        raise UserError(f"--host {host}: cannot resolve it ({e.args[-1] if e.args else e})") from None
    why = "no address"
    for family, kind, proto, _name, addr in infos:
        with socket.socket(family, kind, proto) as sock:
            try:
                sock.bind((addr[0], 0, *addr[2:]))
                return
            except OSError as e:
                why = e.strerror or str(e)
    raise UserError(f"--host {host}: not an address of this machine ({why})")


def read_operator_hash(path: str) -> str:
    """The operator password's hash from ``path`` (``operator.hash`` of ``teleop certs``); UserError
    naming the file if it cannot be read or is not such a hash."""
    from teleop.shared.core.errors import UserError
    from teleop.shared.runtime.security import check_password_hash

    try:
        with open(path, encoding="utf-8") as f:
            text = f.read(4096).strip()
    except (OSError, UnicodeDecodeError) as e:
        raise UserError(f"--operator-hash {path}: cannot read it ({getattr(e, 'strerror', None) or e})") from None
    try:
        check_password_hash(text)
    except ValueError as e:
        raise UserError(f"--operator-hash {path}: {e}") from None
    return text


def _loopback(host: str) -> bool:
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def run(args: argparse.Namespace) -> int:
    import viser

    from teleop.shared.core.config import load_scenario
    from teleop.shared.runtime.session import BusSettings, open_watched
    from teleop.shared.runtime.signals import StopFlag

    info = None
    if getattr(args, "scenario", None):
        from teleop.scenarios import path as scenario_path

        info = RigInfo.from_scenario(load_scenario(scenario_path(args.scenario), list(args.set)))

    check_host(args.host)  # viser retries a bad address for ever, deaf to --duration and SIGTERM
    operator_hash = read_operator_hash(args.operator_hash) if getattr(args, "operator_hash", None) else None
    stop = StopFlag()
    session, link = open_watched(BusSettings.of(args), "dashboard")
    server = None
    view = None
    try:
        view = RigView(session, args.rig, info)
        server = viser.ViserServer(host=args.host, port=args.port, label=f"teleop · {args.rig}", verbose=False)
        port = server.get_port()
        note = "" if port == args.port else f" (port {args.port} was taken)"
        print(f"teleop dashboard: rig {args.rig!r} at http://{args.host}:{port}{note}", flush=True)
        if operator_hash is not None:
            print("teleop dashboard: the page's controls need the operator password (viewing is open)", flush=True)
        elif not _loopback(args.host):
            print(
                f"teleop dashboard: the page's controls are open to anyone who reaches {args.host}:{port} "
                "(--operator-hash FILE locks them; docs/deploy.md)",
                file=sys.stderr,
                flush=True,
            )
        dash = Dashboard(
            server, view, scene_hz=args.rate_hz, chart_hz=args.chart_hz, link=link, operator_hash=operator_hash
        )
        period = 1.0 / args.rate_hz
        deadline = time.monotonic()
        t_end = None if args.duration is None else deadline + args.duration
        failures, next_report = 0, 0.0
        while not stop and (t_end is None or time.monotonic() < t_end):
            try:
                link.poll()
                dash.step(time.monotonic())
            except Exception as e:
                failures += 1
                if time.monotonic() >= next_report:  # at most every 5 s, with a count
                    next_report = time.monotonic() + 5.0
                    print(f"teleop dashboard: a frame failed ({failures} so far): {e!r}", file=sys.stderr)
            deadline += period
            delay = deadline - time.monotonic()
            if delay < 0:
                deadline = time.monotonic()  # fell behind: drop frames rather than catch up
            elif stop.wait(delay):
                break
    finally:
        if server is not None:
            server.stop()
        if view is not None:
            view.close()
        session.close()
    return 0
