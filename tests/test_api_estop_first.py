"""The E-stop's lane (app/api/estop.py): the flag is set before the rest of the app sees the request (issue 15).

Shown on the engine's flag (RunManager.system_state()["estop"]), not on timing: an E-stop whose body has not
arrived yet is held by the body guard (and would be by the audit log, the route's dependencies, or anything else
that awaits), yet its flag is already set; a token the server does not know sets nothing and is answered 401.
"""

import json
import socket
import time

import httpx
import pytest

from api_support import LiveServer, bearer
from app.api.app import API_PREFIX
from app.store.api_db import ApiStore
from test_api_runs import open_server_context


@pytest.fixture()
def served(tmp_path):
    context = open_server_context(tmp_path)
    tokens = {role: context.api.create_token(role, label=f"lane {role}")[0] for role in ("viewer", "operator")}
    with LiveServer(context) as live:
        yield live, context, tokens
    context.close()


def _start_estop(port: int, token: str, body_bytes: int) -> socket.socket:
    """A POST /api/v1/estop whose headers are sent and whose body_bytes of body are not (yet)."""
    sock = socket.create_connection(("127.0.0.1", port), timeout=30)
    sock.sendall(f"POST {API_PREFIX}/estop HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nAuthorization: Bearer {token}\r\n"
                 f"Content-Type: application/json\r\nContent-Length: {body_bytes}\r\n\r\n".encode())
    return sock


def _answer(sock: socket.socket) -> tuple[int, dict]:
    data = b""
    while b"\r\n\r\n" not in data or len(data.partition(b"\r\n\r\n")[2]) < int(
            [line.split(b":")[1] for line in data.split(b"\r\n") if line.lower().startswith(b"content-length")][0]):
        chunk = sock.recv(65536)
        assert chunk, "the connection closed before the answer"
        data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    return int(head.split()[1]), json.loads(body)


def _pressed(manager, within_s: float) -> bool:
    deadline = time.monotonic() + within_s
    while not manager.system_state()["estop"]:
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def test_the_flag_is_set_before_the_request_is_read(served):
    live, context, tokens = served
    manager = context.run_manager
    sock = _start_estop(live.port, tokens["viewer"], body_bytes=2)
    try:
        assert _pressed(manager, within_s=10), "the E-stop waited for its body"
        sock.sendall(b"{}")
        status, answer = _answer(sock)
        assert status == 200 and answer["run_id"] is None
    finally:
        sock.close()
    assert manager.latched_fault is not None and "lane viewer" in manager.latched_fault["cause"]
    context.audit.flush()
    rows = [(a.method, a.path, a.role, a.status) for a in context.api.audit_log(limit=10)]
    assert ("POST", f"{API_PREFIX}/estop", "viewer", 200) in rows  # who pressed it is kept


def test_an_unknown_token_sets_nothing_and_is_401(served):
    live, context, tokens = served
    manager = context.run_manager
    sock = _start_estop(live.port, "hmcl_not-a-token", body_bytes=2)
    try:
        assert not _pressed(manager, within_s=0.5)
        sock.sendall(b"{}")
        status, answer = _answer(sock)
        assert status == 401 and "token" in answer["detail"]
    finally:
        sock.close()
    assert not manager.system_state()["estop"] and manager.latched_fault is None


def test_a_token_made_elsewhere_presses_through_the_route(served, tmp_path):
    """A token another process stored (hmcl token create beside the server) is not in the lane's memory yet: the
    route reads it from the file and presses the E-stop itself."""
    live, context, _ = served
    other = ApiStore(context.data_dir / "hmcl.sqlite")
    token, _ = other.create_token("viewer", label="made elsewhere")
    other.close()
    assert context.api.known_token(token) is None
    with httpx.Client(base_url=live.url, timeout=30) as http:
        assert http.post(f"{API_PREFIX}/estop", headers=bearer(token)).status_code == 200
    assert context.run_manager.system_state()["estop"] and context.api.known_token(token) is not None
