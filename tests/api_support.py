"""Shared set-up of the API tests: a data directory with tokens of each role, and a real uvicorn server."""

import os
import socket
import threading
import time
from pathlib import Path

import uvicorn

from app.api.app import create_app
from app.api.context import AppContext
from app.engine.execution.timing import OverrunPolicy

PROTOCOLS_DIR = Path(__file__).resolve().parent.parent / "protocols"
ROLES = ("viewer", "operator", "admin")
TOLERANT = OverrunPolicy(max_missed_cycles=10**6)
"""Overrun policy of engines in tests about life cycles, links and pages: a loaded test machine must not fault
them on timing (test_engine_loop tests the policy itself)."""


def wait_until_gone(pid: int | str, what: str, timeout_s: float = 10.0) -> None:
    """Wait until process pid has ended (gone, or a zombie nobody reaped); fail naming `what` after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while os.path.exists(f"/proc/{pid}") and "zombie" not in open(f"/proc/{pid}/status").read():
        assert time.monotonic() < deadline, f"{what} outlived its host"
        time.sleep(0.05)


def open_context(data_dir: Path) -> tuple[AppContext, dict]:
    """A context over data_dir with the shipped protocol library, and a token per role."""
    context = AppContext.open(data_dir, protocols_dir=PROTOCOLS_DIR)
    tokens = {role: context.api.create_token(role, label=f"test {role}")[0] for role in ROLES}
    return context, tokens


def bearer(token: str | None) -> dict:
    return {"Authorization": f"Bearer {token}"} if token else {}


class LiveServer:
    """uvicorn serving create_app(context, live_view) on 127.0.0.1 at a port the OS chose, in a thread."""

    def __init__(self, context: AppContext, live_view: bool = False) -> None:
        self.socket = socket.socket()
        self.socket.bind(("127.0.0.1", 0))
        self.port = self.socket.getsockname()[1]
        self.url = f"http://127.0.0.1:{self.port}"
        config = uvicorn.Config(create_app(context, live_view=live_view), log_level="warning", lifespan="on")
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [self.socket]}, daemon=True)

    def __enter__(self) -> "LiveServer":
        self.thread.start()
        deadline = time.monotonic() + 20
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("uvicorn did not start")
            time.sleep(0.02)
        return self

    def __exit__(self, *exc) -> None:
        self.server.should_exit = True
        self.thread.join(10)
        self.socket.close()
