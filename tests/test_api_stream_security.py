"""Live streams: a revoked token is cut within a second, a foreign Origin is refused, and no token reaches a log
line (issue 15, items 5 and 6)."""

import io
import json
import logging
import socket
import threading
import time

import httpx
import pytest
import uvicorn
import uvicorn.logging
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from api_support import LiveServer, bearer
from app.api.app import create_app
from app.api.auth import REVALIDATE_S, WS_SUBPROTOCOL
from app.cli.serve import RedactTokens, redact_logs
from app.view.gate import SECRET_HEADER
from test_api_runs import open_server_context


@pytest.fixture()
def served(tmp_path):
    context = open_server_context(tmp_path)
    with LiveServer(context) as live:
        yield live, context
    context.close()


def _ws(live, query=""):
    return f"ws://127.0.0.1:{live.port}/api/v1/stream{query}"


def test_a_revoked_token_is_cut_from_its_live_streams_within_a_second(served):
    live, context = served
    token, info = context.api.create_token("viewer", label="to revoke")
    found = []

    def read_sse():
        with httpx.Client(base_url=live.url, timeout=30) as http:
            with http.stream("GET", "/api/v1/events", headers=bearer(token)) as response:
                for line in response.iter_lines():
                    found.append(line)
        found.append("ended")

    reader = threading.Thread(target=read_sse)
    with connect(_ws(live), subprotocols=[WS_SUBPROTOCOL, f"bearer.{token}"], open_timeout=10) as ws:
        assert json.loads(ws.recv(timeout=10))["type"] == "idle"
        reader.start()
        time.sleep(0.5)
        context.api.revoke_token(info.id)
        revoked = time.monotonic()
        with pytest.raises(ConnectionClosed):
            while True:
                message = json.loads(ws.recv(timeout=5))
                if message["type"] == "error":
                    assert message["field"] == "token"
        cut_s = time.monotonic() - revoked
    reader.join(5)
    assert found and found[-1] == "ended", "the SSE stream outlived its revoked token"
    assert cut_s < 2 * REVALIDATE_S + 0.5, f"the WebSocket stream ran {cut_s:.2f} s after its token was revoked"


def test_a_websocket_from_another_origin_is_refused(served):
    live, context = served
    token, _ = context.api.create_token("viewer")
    subprotocols = [WS_SUBPROTOCOL, f"bearer.{token}"]
    for origin in ("http://evil.example", f"http://rebound.example:{live.port}"):
        with pytest.raises(InvalidStatus) as refused:
            connect(_ws(live), subprotocols=subprotocols, origin=origin, open_timeout=10)
        assert refused.value.response.status_code == 403
    with connect(_ws(live), subprotocols=subprotocols, origin=f"http://127.0.0.1:{live.port}", open_timeout=10) as ws:
        assert json.loads(ws.recv(timeout=10))["type"] == "idle"
    with httpx.Client(base_url=live.url, timeout=10) as http:
        assert http.get("/api/v1/events", headers={**bearer(token), "Origin": "http://evil.example"}).status_code == 403


def test_streams_refuse_a_rebinding_host(served):
    """DNS rebinding: a page of rebound.example, its name now resolving to 127.0.0.1, opens the streams; its
    requests say Host: rebound.example (and Origin the same), which this server does not answer to."""
    live, context = served
    token, _ = context.api.create_token("viewer")
    rebound = f"rebound.example:{live.port}"
    with pytest.raises(InvalidStatus) as refused:  # the URL's host is the Host header; the socket goes to 127.0.0.1
        connect(f"ws://{rebound}/api/v1/stream", sock=socket.create_connection(("127.0.0.1", live.port)),
                subprotocols=[WS_SUBPROTOCOL, f"bearer.{token}"], open_timeout=10, origin=f"http://{rebound}")
    assert refused.value.response.status_code == 403  # uvicorn refuses a WebSocket closed before accept with 403
    with httpx.Client(base_url=live.url, timeout=10) as http:
        response = http.get("/api/v1/events", headers={**bearer(token), "Host": rebound, "Origin": f"http://{rebound}"})
        assert response.status_code == 421 and response.headers["content-type"] == "application/problem+json"
        assert "rebound.example" in response.json()["detail"]
        with http.stream("GET", "/api/v1/events", headers={**bearer(token), "Host": f"localhost:{live.port}"}) as ok:
            assert ok.status_code == 200


def test_no_token_reaches_the_log(tmp_path):
    """The review: WebSocket handshakes are logged by uvicorn.error with their ?token= in clear. A token in a URL is
    not read any more (401, or the upgrade refused); a client that still sends one must not get it logged."""
    context = open_server_context(tmp_path)
    token, _ = context.api.create_token("viewer")
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    config = uvicorn.Config(create_app(context), log_level="info", lifespan="on")  # uvicorn's logging, as served
    captured = io.StringIO()
    handler = logging.StreamHandler(captured)
    for name in ("uvicorn.error", "uvicorn.access"):
        logging.getLogger(name).addHandler(handler)
    redact_logs()
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    try:
        while not server.started:
            time.sleep(0.02)
        with pytest.raises(InvalidStatus):
            connect(f"ws://127.0.0.1:{port}/api/v1/stream?token={token}", open_timeout=10)
        with connect(f"ws://127.0.0.1:{port}/api/v1/stream", subprotocols=[WS_SUBPROTOCOL, f"bearer.{token}"],
                     open_timeout=10) as ws:
            ws.recv(timeout=10)
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10) as http:
            assert http.get(f"/api/v1/protocols?token={token}").status_code == 401
            assert http.get(f"/api/v1/events?token={token}").status_code == 401
            http.get(f"/api/v1/{token}", headers=bearer(token))
        time.sleep(0.2)
    finally:
        server.should_exit = True
        thread.join(10)
        for name in ("uvicorn.error", "uvicorn.access"):
            logging.getLogger(name).removeHandler(handler)
        context.close()
    log = captured.getvalue()
    assert "WebSocket /api/v1/stream?token=***" in log
    assert token not in log and token[len("hmcl_"):] not in log


def test_redacted_access_log_lines_keep_uvicorn_format():
    """The E-stop review: the redaction left the access log's records without their five arguments, so uvicorn's
    access formatter failed on every request and logging printed a traceback with the whole stack instead, on the
    event loop (the E-stop answered in 60-400 ms under load, benchmarks/estop_load.py)."""
    formatter = uvicorn.logging.AccessFormatter('%(client_addr)s - "%(request_line)s" %(status_code)s',
                                                use_colors=False)
    token = "hmcl_" + "x" * 43
    record = logging.LogRecord("uvicorn.access", logging.INFO, __file__, 1, '%s - "%s %s HTTP/%s" %d',
                               ("127.0.0.1:5000", "GET", f"/api/v1/events?token={token}&a=1", "1.1", 200), None)
    assert RedactTokens().filter(record)
    assert formatter.format(record) == '127.0.0.1:5000 - "GET /api/v1/events?token=***&a=1 HTTP/1.1" 200 OK'
    spread = logging.LogRecord("hmcl", logging.INFO, __file__, 1, "Authorization: Bearer %s", ("abcdefgh12345",), None)
    assert RedactTokens().filter(spread) and spread.getMessage() == "Authorization: Bearer ***"
    header = logging.LogRecord("websockets.client", logging.DEBUG, __file__, 1, "> %s: %s",
                               (SECRET_HEADER, "s3cr3t-of-this-start"), None)
    assert RedactTokens().filter(header) and header.getMessage() == f"> {SECRET_HEADER}: ***"
