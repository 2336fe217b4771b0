"""The live view: a viser server on the loopback interface and the thread that feeds it.

`LiveView(get_buffer, get_alarm)` owns one viser server (display only: a status line, the plots of
app/view/panels and the twin of app/view/scene, no control that changes anything; commands go through
the authenticated API) and a publisher thread. Every 1/rate_hz s the publisher asks get_buffer() for the
telemetry of the active run (None between runs; a new buffer object starts a new window), reads the
rows written since its last read, reduces them (app/view/window) and, while a viewer is connected,
has viser's loop thread apply one batched frame (`server.atomic()`): the twin and the status line in
every frame, the plots in every `rate_hz / PLOT_RATE_HZ`-th (viser resends a plot's whole window at
each change, 8 B per point: the plots are what weighs, the twin's changed props are small). The status
line says what get_alarm() returns (the latched fault or E-stop, None when there is none) before "No run
active" or the run time. The engine runs in its own
process and only ever writes the shared ring, so the publisher cannot delay its steps except by the
CPU it takes; `cpu_seconds` reports that CPU.

viser has no authentication and accepts any Origin (see ../shared/notes/viser.md §3.5): the server
binds to a loopback address only, its port answers only requests that carry a secret made anew at every
start (app/view/gate.py; `upstream_headers` holds it), and people reach it through app/view/proxy.py,
which presents it. viser's banner is never printed: the server's only announced URL is the API's.
"""

import asyncio
import ipaddress
import logging
import threading
import time
from collections.abc import Callable

import viser

from app.engine.execution.telemetry import TelemetryBuffer
from app.view.gate import SECRET_HEADER, gated_viser, new_secret, silenced
from app.view.panels import PANEL_COLUMNS, Panels
from app.view.scene import SCENE_COLUMNS, RigTwin
from app.view.window import LiveWindow

WINDOW_S = 5.0
"""Time the panels show, s."""
BUCKET_ROWS = 120
"""Telemetry rows per envelope bucket (60 ms at 2 kHz: 83 min/max pairs, 166 points per 5 s series, about one
point per 2-3 px of a plot in viser's side panel)."""
SAMPLE_ROWS = 20
"""Telemetry rows per sample of the pressure-volume loop (10 ms at 2 kHz: ~200 points over 3 beats at 91 bpm)."""
PLOT_RATE_HZ = 7.5
"""How often the plots are sent, frames/s (the twin and status line go at the publisher's rate_hz, every 4th
frame at 30 Hz carries the plots). The 5 plots (19 columns × 166 points × 8 B) and the PV loop (~200 × 2 × 8 B)
weigh ~28 kB a plot frame: 10 Hz measured 270 kB/s per viewer with 5 viewers (benchmarks/view_load.py), 7.5 Hz
keeps the view under 300 kB/s with room to spare."""
FRAME_TIMEOUT_S = 1.0
"""Longest wait for viser's loop to apply one frame, s."""
COLUMNS = ("t_s",) + tuple(dict.fromkeys(PANEL_COLUMNS + SCENE_COLUMNS))
"""Telemetry columns the view reads, time first."""
_log = logging.getLogger(__name__)


def _require_loopback(host: str) -> None:
    """ValueError unless host is a loopback address (viser itself has no authentication)."""
    try:
        loopback = host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = False
    if not loopback:
        raise ValueError(f"live view host {host!r} is not a loopback address (allowed: 127.0.0.0/8, ::1, localhost)")


class LiveView:
    """viser server plus publisher thread (module docstring). `start()`, `stop()`, `port`, `upstream_headers`,
    `frames_sent`."""

    def __init__(self, get_buffer: Callable[[], TelemetryBuffer | None], host: str = "127.0.0.1", port: int = 0,
                 *, rate_hz: float = 30.0, get_alarm: Callable[[], str | None] = lambda: None) -> None:
        """port 0 lets the OS choose; rate_hz is the publishing rate, 1-60 frames/s (viser sends ≤ 60); get_alarm:
        the latched alarm in words (None when there is none), shown first in the status line."""
        _require_loopback(host)
        if not 1.0 <= rate_hz <= 60.0:
            raise ValueError(f"live view rate {rate_hz} frames/s is outside 1-60")
        self._get_buffer, self.host, self._requested_port, self.rate_hz = get_buffer, host, port, rate_hz
        self._get_alarm = get_alarm
        self._plot_every = max(1, round(rate_hz / PLOT_RATE_HZ))
        self.server: viser.ViserServer | None = None
        self.frames_sent = 0
        """Batched frames the publisher has sent since start() (none while no viewer is connected)."""
        self.cpu_seconds = 0.0
        """CPU time the publisher has used since start(), s: its thread, plus its frames' updates on viser's
        loop thread (viser's serialisation and sending of them are not included)."""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._buffer: TelemetryBuffer | None = None
        self._window: LiveWindow | None = None
        self._seq = 0
        self._loop_cpu_s = 0.0
        self._secret = ""

    @property
    def port(self) -> int:
        """TCP port viser listens on (after start())."""
        if self.server is None:
            raise RuntimeError("the live view is not started")
        return self.server.get_port()

    @property
    def upstream_headers(self) -> dict[str, str]:
        """Headers a request to viser's port must carry (after start()): this start's secret."""
        if self.server is None:
            raise RuntimeError("the live view is not started")
        return {SECRET_HEADER: self._secret}

    def start(self) -> None:
        """Start the viser server and the publisher thread."""
        if self.server is not None:
            raise RuntimeError("the live view is already started")
        secret = new_secret()
        server = gated_viser(secret, host=self.host, port=self._requested_port, label="hmcl live view", verbose=False)
        if self._requested_port and server.get_port() != self._requested_port:
            taken = server.get_port()
            with silenced():
                server.stop()
            raise RuntimeError(f"live view port {self._requested_port} is busy (viser moved to {taken})")
        server.gui.configure_theme(control_width="large", show_logo=False, show_share_button=False)
        server.gui.main_panel.dock_right()
        server.request_share_url = self._refuse_share_url
        server.initial_camera.position = (0.0, -0.42, 0.12)
        server.initial_camera.look_at = (0.0, 0.0, 0.01)
        self._status = server.gui.add_markdown("No run active")
        self._panels = Panels(server.gui)
        self._twin = RigTwin(server.scene)
        self.server, self._secret = server, secret
        self.frames_sent, self.cpu_seconds, self._loop_cpu_s = 0, 0.0, 0.0
        self._stop.clear()
        self._thread = threading.Thread(target=self._publish, name="hmcl-live-view", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the publisher and the viser server (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if self.server is not None:
            with silenced():
                self.server.stop()
            self.server, self._secret = None, ""
        self._buffer = self._window = None

    def __enter__(self) -> "LiveView":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    @staticmethod
    def _refuse_share_url(*_args, **_kwargs) -> None:
        """Any client can ask viser for a public share tunnel; the view never opens one."""
        _log.warning("live view: a client asked for a public share URL; refused")

    def _publish(self) -> None:
        period = 1.0 / self.rate_hz
        cpu0 = time.thread_time()
        last = next_tick = time.monotonic()
        while not self._stop.wait(max(0.0, next_tick - time.monotonic())):
            now = time.monotonic()
            next_tick = max(next_tick + period, now)
            try:
                self._tick(now - last)
            except Exception:
                _log.exception("live view: frame failed")
            last = now
            self.cpu_seconds = time.thread_time() - cpu0 + self._loop_cpu_s

    def _read(self):
        """New rows of the active run's telemetry, or None when there is none (closed or between runs)."""
        buffer = self._get_buffer()
        try:
            if buffer is not self._buffer:
                self._buffer, self._window = buffer, None
                if buffer is not None and buffer.data is not None:
                    self._seq = max(0, buffer.count - buffer.capacity + 1)
                    self._window = LiveWindow(buffer.names, COLUMNS, WINDOW_S, BUCKET_ROWS, SAMPLE_ROWS)
            if self._window is None:
                return None
            rows, self._seq, _missed = buffer.read_since(self._seq)
        except (TypeError, AttributeError):  # the run manager closed the buffer (its views are None)
            self._window = None
            return None
        return rows

    def _tick(self, dt_s: float) -> None:
        rows = self._read()
        alarm = self._get_alarm()
        if rows is None:
            idle = f"**{alarm}**" if alarm else "No run active"
            if self._status.content != idle:
                self._on_viser_loop(lambda: self._show_idle(idle))
            return
        window = self._window
        window.feed(rows)
        if window.latest is None or not self.server.get_clients():
            return  # nobody watches: keep the window current, send nothing (a new viewer gets the next frame)
        plots = self.frames_sent % self._plot_every == 0
        self._on_viser_loop(lambda: self._send(window, dt_s, plots, alarm))
        self.frames_sent += 1

    def _on_viser_loop(self, update: Callable[[], None]) -> None:
        """Run update on viser's event loop thread and wait for it; add its CPU time to cpu_seconds.

        viser's message buffer wakes its sender with an asyncio.Event set from the calling thread, which
        races with the loop (seen as "deque mutated during iteration" under load); on the loop it cannot."""

        async def run() -> float:
            cpu0 = time.thread_time()
            update()
            return time.thread_time() - cpu0

        self._loop_cpu_s += asyncio.run_coroutine_threadsafe(run(), self.server.get_event_loop()).result(FRAME_TIMEOUT_S)

    def _show_idle(self, text: str) -> None:
        self._status.content = text

    def _send(self, window: LiveWindow, dt_s: float, plots: bool, alarm: str | None) -> None:
        """One batched frame: twin and status line, and the panels when `plots`."""
        with self.server.atomic():
            if plots:
                self._panels.update(window)
            self._twin.update(window, dt_s)
            run_time = f"Run time **{window.latest[0]:.1f} s** since start"
            self._status.content = f"**{alarm}** · {run_time}" if alarm else run_time
