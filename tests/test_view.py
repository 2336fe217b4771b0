"""The live view (app/view): display window, twin and panels, publisher rate, auth-gated proxy, headless Chromium.

Real servers on 127.0.0.1 with OS-chosen ports: a LiveView over a synthetic telemetry buffer that a
thread writes at 2 kHz in real time, behind a minimal FastAPI app whose require_viewer accepts one
fixed token. The browser test drives Debian's /usr/bin/chromium (scripts/test.sh installs it) and
saves screenshots under test-artifacts/.
"""

import asyncio
import math
import tempfile
import threading
import time
from pathlib import Path

import httpx
import msgspec
import numpy as np
import pytest
import uvicorn
import websockets
from fastapi import FastAPI, HTTPException
from starlette.requests import HTTPConnection
from websockets.sync.client import connect

from app.engine.limits import ENGINE_STEP_S
from app.engine.execution.step import telemetry_signals
from app.engine.execution.program import PROGRAM_SIGNALS
from app.engine.execution.telemetry import TelemetryBuffer
from app.units import gauge_mmhg_to_abs_pa, hz_to_rpm, lmin_to_m3s, ml_to_m3, mm_to_m, rpm_to_hz
from app.view import live as live_module
from app.view.live import COLUMNS, LiveView
from app.view.panels import TIME_PANELS, pv_range_ml
from app.view.gate import SECRET_HEADER
from app.view.proxy import COOKIE, mount_view
from app.view.scene import PRESSURE_COLOUR_MMHG, arrow_points, pressure_colour
from app.view.window import LiveWindow

TOKEN = "view-test-token-0123456789"
ARTIFACTS = Path(__file__).resolve().parent.parent / "test-artifacts"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run"]
HR_BPM = 91.0
SIGNALS = telemetry_signals(PROGRAM_SIGNALS)


def synthetic_rows(t_s: np.ndarray, names: tuple, u_gp_V: float = 0.0) -> np.ndarray:
    """Telemetry rows of a plausible heartbeat at HR_BPM (SI, absolute pressures), NaN where not modelled;
    u_gp_V > 0 makes it the state-of-the-art design's (gear pump) telemetry."""
    phase = 2 * np.pi * t_s * HR_BPM / 60.0
    systole = np.maximum(np.sin(phase), 0.0) ** 2
    p_lv = gauge_mmhg_to_abs_pa(8.0 + 100.0 * systole)
    values = {
        "t_s": t_s, "sensor_t_s": t_s, "sensor_p_lv_Pa": p_lv, "w_lv_Pa": p_lv, "y_ref_lv_Pa": p_lv,
        "sensor_p_ao_Pa": gauge_mmhg_to_abs_pa(80.0 + 15.0 * np.sin(phase - 0.5)),
        "w_ao_Pa": gauge_mmhg_to_abs_pa(80.0 + 15.0 * np.sin(phase - 0.5)),
        "y_ref_ao_Pa": gauge_mmhg_to_abs_pa(80.0 + 15.0 * np.sin(phase - 0.6)),
        "sensor_h_lv_m": mm_to_m(35.0 + 3.0 * np.sin(phase)), "sensor_h_ao_m": mm_to_m(35.0 - 3.0 * np.sin(phase)),
        "w_h_ao_m": np.full_like(t_s, mm_to_m(35.0)),
        "sensor_q_pump_m3_s": lmin_to_m3s(4.0 + np.sin(phase)), "sensor_q_back_m3_s": lmin_to_m3s(2.3 + 0 * t_s),
        "sensor_x_hv_steps": 1193.0 + 10.0 * np.sin(phase), "sensor_pump_speed_Hz": np.full_like(t_s, rpm_to_hz(4450)),
        "command_x_pv_lv": 0.3 * np.sin(phase), "command_x_pv_ao": -0.3 * np.sin(phase),
        "command_u_gp_V": np.full_like(t_s, u_gp_V), "v_lv_m3": ml_to_m3(100.0 + 40.0 * np.cos(phase)),
        "hr_bpm": np.full_like(t_s, HR_BPM),
    }
    rows = np.full((len(t_s), len(names)), np.nan)
    for j, name in enumerate(names):
        if name in values:
            rows[:, j] = values[name]
    return rows


class SyntheticEngine:
    """A thread writing synthetic rows into a TelemetryBuffer at 2 kHz in real time (100 rows per 50 ms)."""

    def __init__(self, signals=SIGNALS) -> None:
        self.buffer = TelemetryBuffer(signals, 20000)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        k, start = 0, time.monotonic()
        while not self._stop.wait(0.05):
            due = int((time.monotonic() - start) / ENGINE_STEP_S)
            for row in synthetic_rows(np.arange(k, due) * ENGINE_STEP_S, self.buffer.names):
                self.buffer.write(row)
            k = due

    def __enter__(self) -> "SyntheticEngine":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self.buffer.close()


REVOKED = threading.Event()
"""Set: the test's auth refuses TOKEN too (as if it had been revoked)."""


def fake_require_viewer(connection: HTTPConnection) -> None:
    """The test's auth: only `Authorization: Bearer TOKEN` passes, until REVOKED is set."""
    if connection.headers.get("authorization") != f"Bearer {TOKEN}" or REVOKED.is_set():
        raise HTTPException(401, "unauthorized")


class ApiServer:
    """uvicorn serving a minimal FastAPI app with the view mounted, in a thread, on an OS-chosen port."""

    def __init__(self, live_view: LiveView) -> None:
        app = FastAPI()
        mount_view(app, live_view, fake_require_viewer)
        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning"))
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> "ApiServer":
        self.thread.start()
        deadline = time.monotonic() + 10
        while not self.server.started:
            assert time.monotonic() < deadline, "uvicorn did not start"
            time.sleep(0.02)
        self.port = self.server.servers[0].sockets[0].getsockname()[1]
        return self

    def __exit__(self, *exc) -> None:
        self.server.should_exit = True
        self.thread.join(10)


CAMERA_HELLO = msgspec.msgpack.encode({
    "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.0, -0.4, 0.1], "fov": 1.0,
    "near": 0.01, "far": 10.0, "image_height": 480, "image_width": 640, "look_at": [0.0, 0.0, 0.0],
    "up_direction": [0.0, 0.0, 1.0]})
"""What a browser sends first: viser counts a connection as a viewer from its first camera message."""


class Viewer:
    """A raw WebSocket viewer straight on a started LiveView's viser port (with its secret, as the proxy connects),
    reading every frame in a thread."""

    def __init__(self, view: LiveView) -> None:
        self.socket = connect(f"ws://127.0.0.1:{view.port}", subprotocols=["viser-v1.1.1"], max_size=None,
                              additional_headers=view.upstream_headers)
        self.socket.send(CAMERA_HELLO)
        self.frames = 0
        self.thread = threading.Thread(target=self._read, daemon=True)

    def _read(self) -> None:
        try:
            for _message in self.socket:
                self.frames += 1
        except websockets.ConnectionClosed:
            pass

    def __enter__(self) -> "Viewer":
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.socket.close()
        self.thread.join(5)


@pytest.fixture(scope="module")
def rig():
    """(engine, live view, api server) shared by the server-level tests."""
    with SyntheticEngine() as engine, LiveView(lambda: engine.buffer) as view, ApiServer(view) as api:
        yield engine, view, api


# -- display window, twin and panel helpers (known answers) --------------------------------------------------------

def test_window_envelope_holds_bucket_extremes_and_trims_to_its_seconds():
    names = ("t_s", "a", "b")
    window = LiveWindow(names, ("t_s", "b", "missing"), seconds=1.0, bucket_rows=4, sample_rows=2)
    t = np.arange(0, 3.0, 0.01)  # 300 rows at 100 Hz
    rows = np.column_stack((t, np.zeros_like(t), np.sin(2 * np.pi * t)))
    window.feed(rows[:150])
    window.feed(rows[150:])
    assert window.present == {"t_s", "b"}
    b = rows[:, 2]
    env = window.envelope
    # 75 buckets of 4 rows: each gives (first t, earlier extreme), (last t, later extreme); the last 1 s is kept
    first_bucket = int(round((env[0, 0] / 0.01))) // 4
    falling = 0
    for i in range(len(env) // 2):
        k = first_bucket + i
        bucket = b[4 * k:4 * k + 4]
        in_order = (bucket.min(), bucket.max()) if bucket.argmin() < bucket.argmax() else (bucket.max(), bucket.min())
        falling += bucket[-1] < bucket[0]
        assert (env[2 * i, 1], env[2 * i + 1, 1]) == in_order
        assert env[2 * i, 0] == t[4 * k] and env[2 * i + 1, 0] == t[4 * k + 3]
    assert falling > 10
    assert env[-1, 0] == t[-1] and env[0, 0] >= t[-1] - 1.0 > env[0, 0] - 0.04
    assert np.isnan(env[:, 2]).all()
    every_other = t[::2]
    np.testing.assert_array_equal(window.samples[:, 0], every_other[every_other >= every_other[-1] - 1.0])
    np.testing.assert_array_equal(window.latest[:2], rows[-1, [0, 2]])


def test_window_keeps_a_partial_bucket_for_the_next_feed():
    window = LiveWindow(("t_s", "x"), ("t_s", "x"), seconds=100.0, bucket_rows=10, sample_rows=5)
    rows = np.column_stack((np.arange(25.0), np.arange(25.0)))
    window.feed(rows[:7])
    assert len(window.envelope) == 0 and window.latest[1] == 6.0
    window.feed(rows[7:])
    np.testing.assert_array_equal(window.envelope[:, 1], [0, 9, 10, 19])
    np.testing.assert_array_equal(window.samples[:, 1], [0, 5, 10, 15])


def test_pressure_colour_runs_blue_to_red_and_arrows_follow_the_flow():
    low, high = PRESSURE_COLOUR_MMHG
    assert pressure_colour(low) == (40, 60, 240) and pressure_colour(high) == (240, 60, 40)
    assert pressure_colour(high + 100) == pressure_colour(high) and pressure_colour(math.nan) == (128, 128, 128)
    forward, backward = arrow_points((0, 0, 0), (1, 0, 0), lmin_to_m3s(4.0)), arrow_points((0, 0, 0), (1, 0, 0),
                                                                                       lmin_to_m3s(-2.0))
    assert forward[0, 1, 0] == pytest.approx(-2 * backward[0, 1, 0]) and forward[0, 1, 0] > 0


def test_pv_volume_axis_snaps_to_whole_steps():
    assert pv_range_ml(np.array([61.0, 139.5, np.nan])) == (60.0, 140.0)
    assert pv_range_ml(np.array([np.nan])) == (0.0, 20.0)


def test_live_view_binds_loopback_only():
    with pytest.raises(ValueError, match="not a loopback"):
        LiveView(lambda: None, host="0.0.0.0")


# -- publisher ----------------------------------------------------------------------------------------------------

def test_publisher_streams_frames_to_a_connected_viewer(rig):
    """Frames keep flowing while a viewer is connected (their rate and CPU cost: benchmarks/view_load.py)."""
    _engine, view, _api = rig
    with Viewer(view) as viewer:
        time.sleep(0.3)
        frames0, received0 = view.frames_sent, viewer.frames
        time.sleep(1.0)
        assert view.frames_sent > frames0 and viewer.frames > received0


def test_publisher_sends_nothing_while_nobody_watches():
    buffer = TelemetryBuffer(SIGNALS, 4000)
    for row in synthetic_rows(np.arange(800) * ENGINE_STEP_S, buffer.names):
        buffer.write(row)
    with LiveView(lambda: buffer) as view:
        time.sleep(0.3)
        assert view.frames_sent == 0 and view._window.latest[0] == 799 * ENGINE_STEP_S
        with Viewer(view):
            time.sleep(0.3)
            assert view.frames_sent > 0
    buffer.close()


def test_view_follows_runs_coming_and_going():
    current = {"buffer": None}
    with LiveView(lambda: current["buffer"], rate_hz=50.0) as view, Viewer(view):
        time.sleep(0.2)
        assert view.frames_sent == 0 and view._status.content == "No run active"
        first = TelemetryBuffer(SIGNALS, 4000)
        for row in synthetic_rows(np.arange(400) * ENGINE_STEP_S, first.names):
            first.write(row)
        current["buffer"] = first
        time.sleep(0.2)
        assert view.frames_sent > 0 and view._status.content.startswith("Run time **0.2 s**")
        current["buffer"] = None
        first.close()
        time.sleep(0.1)
        sent = view.frames_sent
        time.sleep(0.2)
        assert view.frames_sent == sent and view._status.content == "No run active"
        second = TelemetryBuffer(SIGNALS, 4000)
        for row in synthetic_rows(np.arange(100) * ENGINE_STEP_S, second.names):
            second.write(row)
        current["buffer"] = second
        time.sleep(0.2)
        assert view._window.latest[0] == 99 * ENGINE_STEP_S  # a new run starts a new window
        second.close()


def test_plots_go_at_the_plot_rate_and_the_twin_at_every_frame():
    """The plots weigh (viser resends their whole window): they go in every rate_hz / PLOT_RATE_HZ-th frame, the
    twin and the status line in every frame."""
    buffer = TelemetryBuffer(SIGNALS, 4000)
    for row in synthetic_rows(np.arange(800) * ENGINE_STEP_S, buffer.names):
        buffer.write(row)
    with LiveView(lambda: buffer, rate_hz=30.0) as view, Viewer(view):
        counts = {"plots": 0, "twin": 0}

        def counted(name, update):
            def wrapper(*args):
                counts[name] += 1
                return update(*args)
            return wrapper

        view._panels.update = counted("plots", view._panels.update)
        view._twin.update = counted("twin", view._twin.update)
        time.sleep(1.0)
        twin, plots = counts["twin"], counts["plots"]
    buffer.close()
    every = round(30.0 / live_module.PLOT_RATE_HZ)
    assert every == 4 and twin > 10 and abs(plots - twin / every) <= 1, (twin, plots)


def test_status_line_says_a_latched_estop_between_runs_and_during_one():
    alarm = {"text": "E-stop latched"}
    current = {"buffer": None}
    with LiveView(lambda: current["buffer"], rate_hz=50.0, get_alarm=lambda: alarm["text"]) as view, Viewer(view):
        time.sleep(0.2)
        assert view._status.content == "**E-stop latched**"  # not "No run active"
        buffer = TelemetryBuffer(SIGNALS, 4000)
        for row in synthetic_rows(np.arange(400) * ENGINE_STEP_S, buffer.names):
            buffer.write(row)
        current["buffer"] = buffer
        time.sleep(0.2)
        assert view._status.content.startswith("**E-stop latched** · Run time **0.2 s**")
        alarm["text"], current["buffer"] = None, None
        time.sleep(0.2)
        assert view._status.content == "No run active"
    buffer.close()


def test_scene_labels_show_clinical_units():
    buffer = TelemetryBuffer(SIGNALS, 4000)
    t = np.arange(800) * ENGINE_STEP_S
    for row in synthetic_rows(t, buffer.names):
        buffer.write(row)
    with LiveView(lambda: buffer) as view, Viewer(view):
        deadline = time.monotonic() + 5
        while view.frames_sent == 0:
            assert time.monotonic() < deadline
            time.sleep(0.02)
        twin = view._twin
        phase = 2 * np.pi * t[-1] * HR_BPM / 60.0
        p_lv = 8.0 + 100.0 * max(math.sin(phase), 0.0) ** 2
        assert twin.reservoirs["lv"].label.text == f"LV  {p_lv:.0f} mmHg · {35.0 + 3.0 * math.sin(phase):.1f} mm"
        assert twin.pump_label.text.startswith(f"HeartMate 3  {hz_to_rpm(rpm_to_hz(4450)):.0f} rpm")
        assert twin.back_label.text.startswith(f"pinch valve {1193.0 + 10.0 * math.sin(phase):.0f} steps")
        assert view._panels.pv.visible
    buffer.close()


def test_twin_shows_the_gear_pump_of_the_state_of_the_art_design():
    buffer = TelemetryBuffer(SIGNALS, 4000)
    for row in synthetic_rows(np.arange(800) * ENGINE_STEP_S, buffer.names, u_gp_V=1.65):
        buffer.write(row)
    with LiveView(lambda: buffer) as view, Viewer(view):
        deadline = time.monotonic() + 5
        while view.frames_sent == 0:
            assert time.monotonic() < deadline
            time.sleep(0.02)
        twin = view._twin
        assert twin.gear.visible and not twin.pinch.visible
        assert twin.back_label.text == "gear pump 1.65 V · backflow 2.30 L/min"
        assert twin.gear.color == (140, 60, 140)  # half of the 3.3 V limit: halfway from blue to red
    buffer.close()


def test_pv_panel_hidden_without_a_volume_column():
    signals = tuple(s for s in SIGNALS if s[0] != "v_lv_m3")
    buffer = TelemetryBuffer(signals, 4000)
    for row in synthetic_rows(np.arange(800) * ENGINE_STEP_S, buffer.names):
        buffer.write(row)
    with LiveView(lambda: buffer) as view, Viewer(view):
        deadline = time.monotonic() + 5
        while view.frames_sent < 2:
            assert time.monotonic() < deadline
            time.sleep(0.02)
        assert "v_lv_m3" not in view._window.present and not view._panels.pv.visible
    buffer.close()


# -- proxy and auth ------------------------------------------------------------------------------------------------

def _http_status(port: int, path: str, headers: dict | None = None) -> int:
    return httpx.get(f"http://127.0.0.1:{port}{path}", headers=headers or {}, follow_redirects=False).status_code


async def _handshake(port: int, **kwargs):
    """('accepted', first frame bytes) or ('refused', HTTP status or close code)."""
    try:
        async with websockets.connect(f"ws://127.0.0.1:{port}/view", subprotocols=["viser-v1.1.1"],
                                      open_timeout=5, **kwargs) as ws:
            return "accepted", await asyncio.wait_for(ws.recv(), 5)
    except websockets.InvalidStatus as refused:
        return "refused", refused.response.status_code
    except websockets.ConnectionClosed as closed:
        return "refused", closed.rcvd.code if closed.rcvd else None


def _ticket(port: int) -> str:
    """A single-use ticket for TOKEN, as the dashboard asks for one."""
    answer = httpx.post(f"http://127.0.0.1:{port}/view/ticket", headers={"authorization": f"Bearer {TOKEN}"})
    assert answer.status_code == 200, answer.text
    return answer.json()["ticket"]


def _session(port: int) -> str:
    """A view session's cookie value, as the dashboard's iframe gets one: a ticket for TOKEN, redeemed."""
    page = httpx.get(f"http://127.0.0.1:{port}/view/?ticket={_ticket(port)}", follow_redirects=False)
    assert page.status_code == 303 and page.headers["location"] == "/view/"
    return page.cookies[COOKIE]


def test_unauthenticated_page_and_websocket_are_refused(rig):
    _engine, _view, api = rig
    session = _session(api.port)
    assert _http_status(api.port, "/view/") == 401
    assert _http_status(api.port, f"/view/?token={TOKEN}") == 401  # a token in the URL is not read
    assert _http_status(api.port, "/view/?ticket=wrong") == 401
    assert _http_status(api.port, "/view/", {"cookie": f"{COOKIE}=wrong"}) == 401
    assert _http_status(api.port, "/view/", {"cookie": f"{COOKIE}={TOKEN}"}) == 401  # the cookie holds a session
    assert _http_status(api.port, "/view/", {"cookie": f"{COOKIE}={session}"}) == 200
    assert _http_status(api.port, "/view/", {"authorization": f"Bearer {TOKEN}"}) == 200
    assert asyncio.run(_handshake(api.port)) == ("refused", 401)
    assert asyncio.run(_handshake(api.port, additional_headers={"cookie": f"{COOKIE}=wrong"})) == ("refused", 401)
    cross_site = {"cookie": f"{COOKIE}={session}", "origin": "https://evil.example"}
    assert asyncio.run(_handshake(api.port, additional_headers=cross_site)) == ("refused", 403)
    kind, frame = asyncio.run(_handshake(api.port, additional_headers={"cookie": f"{COOKIE}={session}"}))
    assert kind == "accepted" and isinstance(frame, bytes) and len(frame) > 16


async def _direct(view: LiveView, headers: dict | None = None):
    """A WebSocket straight to viser's port, as a local user or a DNS-rebinding page would open it."""
    try:
        async with websockets.connect(f"ws://127.0.0.1:{view.port}", subprotocols=["viser-v1.1.1"], open_timeout=5,
                                      additional_headers=headers or {}) as ws:
            await ws.send(CAMERA_HELLO)
            return "accepted", await asyncio.wait_for(ws.recv(), 5)
    except websockets.InvalidStatus as refused:
        return "refused", refused.response.status_code


def test_viser_port_answers_only_the_proxy(rig):
    """Issue 15 item 5: viser's own loopback port served the view to anyone, with no credential."""
    _engine, view, api = rig
    assert _http_status(view.port, "/") == 403
    assert _http_status(view.port, "/", {"origin": f"http://127.0.0.1:{view.port}"}) == 403
    assert asyncio.run(_direct(view)) == ("refused", 403)
    assert asyncio.run(_direct(view, {SECRET_HEADER: "guess"})) == ("refused", 403)
    kind, frame = asyncio.run(_direct(view, view.upstream_headers))  # what the proxy presents
    assert kind == "accepted" and len(frame) > 16
    kind, frame = asyncio.run(_handshake(api.port, additional_headers={"cookie": f"{COOKIE}={_session(api.port)}"}))
    assert kind == "accepted" and len(frame) > 16


def test_every_start_has_a_new_secret():
    with LiveView(lambda: None) as first:
        secret = first.upstream_headers[SECRET_HEADER]
        assert len(secret) >= 43
    with LiveView(lambda: None) as second:
        assert second.upstream_headers[SECRET_HEADER] != secret


def test_a_revoked_token_is_cut_from_an_open_view(rig):
    """Issue 15 item 5: a connection already open was not cut when its token was revoked."""
    _engine, _view, api = rig
    session = _session(api.port)

    async def watch():
        async with websockets.connect(f"ws://127.0.0.1:{api.port}/view", subprotocols=["viser-v1.1.1"],
                                      additional_headers={"cookie": f"{COOKIE}={session}"}, open_timeout=5) as ws:
            await asyncio.wait_for(ws.recv(), 5)
            REVOKED.set()
            revoked = time.monotonic()
            try:
                while True:
                    await asyncio.wait_for(ws.recv(), 5)
            except websockets.ConnectionClosed as closed:
                return closed.rcvd.code if closed.rcvd else None, time.monotonic() - revoked

    try:
        code, cut_s = asyncio.run(watch())
    finally:
        REVOKED.clear()
    assert code == 1008 and cut_s < 1.5


def test_a_share_url_request_opens_no_tunnel(rig, caplog):
    _engine, view, _api = rig
    with caplog.at_level("WARNING", logger="app.view.live"), Viewer(view) as viewer:
        viewer.socket.send(msgspec.msgpack.encode({"type": "ShareUrlRequest"}))
        deadline = time.monotonic() + 5
        while not any("share URL" in r.getMessage() for r in caplog.records):
            assert time.monotonic() < deadline, "the share request never reached the refusal"
            time.sleep(0.02)
    assert view.server._share_tunnel is None


# -- headless Chromium ---------------------------------------------------------------------------------------------

UPLOT_X0 = "() => Object.values(window.__viserTestpoints.uplots).map(u => u.chart.data[0][0])"


def test_browser_shows_the_live_view_through_the_proxy(rig):
    from playwright.sync_api import sync_playwright

    _engine, _view, api = rig
    assert Path(CHROMIUM).exists(), "Debian's chromium is missing: run scripts/test.sh (it installs it)"
    ARTIFACTS.mkdir(exist_ok=True)
    external = []
    with tempfile.TemporaryDirectory() as profile, sync_playwright() as p:
        context = p.chromium.launch_persistent_context(profile, executable_path=CHROMIUM, headless=True,
                                                       args=CHROMIUM_ARGS, viewport={"width": 1000, "height": 640})
        try:
            page = context.new_page()
            page.on("request", lambda r: None if r.url.startswith(("http://127.0.0.1", "ws://127.0.0.1", "blob:",
                                                                   "data:")) else external.append(r.url))
            page.goto(f"http://127.0.0.1:{api.port}/view/?ticket={_ticket(api.port)}")
            assert page.url == f"http://127.0.0.1:{api.port}/view/"
            page.wait_for_function("() => Object.keys(window.__viserTestpoints?.uplots || {}).length >= 6",
                                   timeout=30_000)
            x0 = page.evaluate(UPLOT_X0)
            # every time panel's window moves on by two seconds of run time while the page is open
            page.wait_for_function(f"x0 => ({UPLOT_X0})().slice(0, 5).every((x, i) => x >= x0[i] + 2.0)", arg=x0,
                                   timeout=20_000)
            nodes = page.evaluate("() => Object.keys(window.__viserSceneTree.getState())")
            assert {"/rig/lv/fluid", "/rig/ao/air", "/rig/hm3/rotor", "/rig/pinch/slide", "/rig/flow/pump"} <= set(nodes)
            text = page.evaluate("() => document.body.innerText")
            assert all(panel.title in text for panel in TIME_PANELS) and "Run time" in text
            page.screenshot(path=str(ARTIFACTS / "view_live.png"))
            page.evaluate("() => [...document.querySelectorAll('.uplot-container')].pop().scrollIntoView()")
            page.screenshot(path=str(ARTIFACTS / "view_panels.png"))
            assert external == []
        finally:
            context.close()


def test_columns_cover_time_first():
    assert COLUMNS[0] == "t_s" and len(set(COLUMNS)) == len(COLUMNS)
    assert set(COLUMNS) <= {name for name, _ in SIGNALS}
    assert live_module.BUCKET_ROWS % live_module.SAMPLE_ROWS == 0
