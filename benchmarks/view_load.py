"""Engine deadline statistics with 0, 1 and 5 connected live-view viewers, side by side (issue 6).

Like `hmcl serve` will: one process holds the run manager, the live view (viser on 127.0.0.1 and its
30 Hz publisher) and a uvicorn API with the view mounted (app/view/proxy.py, a fixed test token). For
each viewer count it runs protocols/partial-91.yaml paced (20 s) through the run manager, the engine
in its own process, while the viewers watch through the proxy, and prints the engine's missed
deadlines, lateness and execution time, the frames the publisher sent, the CPU the publisher thread
and the whole server process took, and what each viewer received (frames/s and kB/s; issue 16's budget is
300 kB/s per viewer).

Viewers (`--viewers`): `ws` (default) are raw WebSocket clients in one child process that speak to
the proxy like the browser's worker does and read every frame (the server's cost of a viewer without
a browser's CPU on this machine); `chromium` are headless Chromium pages (/usr/bin/chromium, one
browser in a child process, 800×500 viewports) that render the view with software WebGL, so on a
small machine they compete with the engine for the CPU as a browser on the rig's PC would.

    python3 benchmarks/view_load.py [--viewers ws|chromium] [--counts 0 1 5]
"""

import argparse
import asyncio
import multiprocessing as mp
import os
import tempfile
import threading
import time
from pathlib import Path

import httpx
import msgspec
import uvicorn
import websockets
from fastapi import FastAPI, HTTPException

from app.engine.execution.timing import OverrunPolicy
from app.runtime.manager import RunManager
from app.view.live import LiveView
from app.view.proxy import VIEW_PATH, mount_view

ROOT = Path(__file__).resolve().parent.parent
TOKEN = "view-load-benchmark-token"
TOLERANT = OverrunPolicy(max_missed_cycles=10**9)
"""The benchmark measures misses; it must not fault on them."""
CAMERA_HELLO = msgspec.msgpack.encode({
    "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.0, -0.4, 0.1], "fov": 1.0,
    "near": 0.01, "far": 10.0, "image_height": 480, "image_width": 640, "look_at": [0.0, 0.0, 0.0],
    "up_direction": [0.0, 0.0, 1.0]})
"""What a browser sends first: viser counts a connection as a viewer from its first camera message."""
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run"]


def require_token(connection) -> None:
    """The benchmark's auth: one fixed bearer token."""
    if connection.headers.get("authorization") != f"Bearer {TOKEN}":
        raise HTTPException(401, "unauthorized")


def in_window(arrivals: list, window) -> tuple:
    """(frames, bytes, s) of the (time.monotonic(), bytes) arrivals inside the parent's window [start, end]."""
    start, end = window[0], window[1]
    inside = [size for t, size in arrivals if start <= t <= end]
    return len(inside), sum(inside), end - start


def ws_viewers(port: int, count: int, ready, stop, window, results) -> None:
    """Child process: `count` raw WebSocket viewers through the proxy until stop; puts (frames, bytes, s) each."""

    async def viewer():
        arrivals = []
        async with websockets.connect(f"ws://127.0.0.1:{port}{VIEW_PATH}", subprotocols=["viser-v1.1.1"],
                                      additional_headers={"authorization": f"Bearer {TOKEN}"}, max_size=None) as ws:
            await ws.send(CAMERA_HELLO)
            while not stop.is_set():
                try:
                    message = await asyncio.wait_for(ws.recv(), 0.5)
                except asyncio.TimeoutError:
                    continue
                arrivals.append((time.monotonic(), len(message)))
        return in_window(arrivals, window)

    async def main():
        tasks = [asyncio.create_task(viewer()) for _ in range(count)]
        await asyncio.sleep(1.0)
        ready.set()
        return await asyncio.gather(*tasks)

    for result in asyncio.run(main()):
        results.put(result)


def chromium_viewers(port: int, count: int, ready, stop, window, results) -> None:
    """Child process: `count` headless Chromium pages on the view until stop; puts (frames, bytes, s) each."""
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as profile, sync_playwright() as p:
        context = p.chromium.launch_persistent_context(profile, executable_path="/usr/bin/chromium", headless=True,
                                                       args=CHROMIUM_ARGS, viewport={"width": 800, "height": 500})
        pages = []
        for _ in range(count):
            page, arrivals = context.new_page(), []

            def on_socket(ws, arrivals=arrivals):
                ws.on("framereceived", lambda payload: arrivals.append((time.monotonic(), len(payload))))

            page.on("websocket", on_socket)
            ticket = httpx.post(f"http://127.0.0.1:{port}{VIEW_PATH}/ticket",
                                headers={"authorization": f"Bearer {TOKEN}"}).json()["ticket"]
            page.goto(f"http://127.0.0.1:{port}{VIEW_PATH}/?ticket={ticket}")
            page.wait_for_function("() => Object.keys(window.__viserTestpoints?.uplots || {}).length >= 5",
                                   timeout=60_000)
            pages.append((page, arrivals))
        ready.set()
        while not stop.is_set():
            pages[0][0].wait_for_timeout(200)  # lets Playwright dispatch the frame events
        for _page, arrivals in pages:
            results.put(in_window(arrivals, window))
        context.close()


class ApiThread:
    """uvicorn serving the app in a thread of this process on an OS-chosen port."""

    def __init__(self, app: FastAPI) -> None:
        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning"))
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> int:
        self.thread.start()
        while not self.server.started:
            time.sleep(0.02)
        return self.server.servers[0].sockets[0].getsockname()[1]

    def __exit__(self, *exc) -> None:
        self.server.should_exit = True
        self.thread.join(10)


def measure(manager: RunManager, view: LiveView, port: int, protocol: str, count: int, kind: str) -> dict:
    """One paced run with `count` viewers of `kind`; the engine's timing and the view's figures."""
    context = mp.get_context("spawn")
    ready, stop, results = context.Event(), context.Event(), context.Queue()
    window = context.Array("d", 2, lock=False)
    child = None
    if count:
        target = ws_viewers if kind == "ws" else chromium_viewers
        child = context.Process(target=target, args=(port, count, ready, stop, window, results), daemon=True)
        child.start()
        ready.wait(120)
    run_id = manager.start(protocol, source="<view-load>", paced=True)
    while manager.active.telemetry.count == 0 and not manager.wait(run_id, 0.01):
        pass  # the engine process starts (some seconds): measure from its first telemetry row on
    frames0, cpu0, times0, wall0 = view.frames_sent, view.cpu_seconds, os.times(), time.monotonic()
    while not manager.active.state.terminal and not manager.wait(run_id, 0.01):
        pass  # streaming until the run ends
    wall1 = time.monotonic()
    frames1, cpu1, times1 = view.frames_sent, view.cpu_seconds, os.times()
    manager.wait(run_id)
    wall = wall1 - wall0
    window[0], window[1] = wall0, wall1
    report = manager.status()["report"]
    stop.set()
    viewers = [results.get(timeout=60) for _ in range(count)]
    if child is not None:
        child.join(30)
    return {"timing": report["timing"], "fps": (frames1 - frames0) / wall, "publisher_cpu": (cpu1 - cpu0) / wall,
            "process_cpu": (times1.user + times1.system - times0.user - times0.system) / wall,
            "viewers": viewers}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--viewers", choices=("ws", "chromium"), default="ws", help="kind of viewer (default ws)")
    parser.add_argument("--counts", type=int, nargs="+", default=[0, 1, 5], help="viewer counts (default 0 1 5)")
    parser.add_argument("--protocol", default=str(ROOT / "protocols" / "partial-91.yaml"))
    args = parser.parse_args()
    protocol = Path(args.protocol).read_text()
    with tempfile.TemporaryDirectory() as data_dir:
        manager = RunManager(data_dir, policy=TOLERANT)

        def active_telemetry():
            run = manager.active
            return None if run is None or run.finished.is_set() else run.telemetry

        app = FastAPI()
        with LiveView(active_telemetry) as view:
            mount_view(app, view, require_token)
            with ApiThread(app) as port:
                rows = [(count, measure(manager, view, port, protocol, count, args.viewers)) for count in args.counts]
        manager.close()
    print(f"{Path(args.protocol).name} paced, engine in its own process; viewers: {args.viewers}; "
          f"lateness and execution in µs; CPU in % of one core")
    print(f"{'viewers':>7s} {'missed':>9s} {'cycles':>7s} {'late p99':>9s} {'p99.9':>8s} {'max':>8s} "
          f"{'exec':>6s} {'p99':>6s} {'frames/s':>9s} {'publ. CPU':>9s} {'proc CPU':>9s}  per viewer frames/s, kB/s")
    for count, r in rows:
        t, late, execution = r["timing"], r["timing"]["lateness"], r["timing"]["execution"]
        per_viewer = ", ".join(f"{f / s:.1f} {b / s / 1e3:.0f}" for f, b, s in r["viewers"]) or "-"
        print(f"{count:7d} {t['missed_fraction'] * 100:8.3f}% {t['missed_cycles']:7d} {late['p99_us']:9.1f} "
              f"{late['p99_9_us']:8.1f} {late['max_us']:8.1f} {execution['mean_us']:6.1f} {execution['p99_us']:6.1f} "
              f"{r['fps']:9.1f} {r['publisher_cpu'] * 100:8.1f}% {r['process_cpu'] * 100:8.1f}%  {per_viewer}")


if __name__ == "__main__":
    main()
