"""Auth: each endpoint x {no token, viewer, operator, admin}; WebSocket tokens, none in URLs; streams' Host and
Origin; hashed storage; audit log."""

import secrets
import sqlite3

import pytest
from fastapi import Depends, WebSocket
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from api_support import PROTOCOLS_DIR, ROLES, bearer, open_context
from app.api.app import create_app
from app.api.auth import LOCAL_HOSTS, WS_SUBPROTOCOL, allowed_hosts, ensure_admin_token, host_name, require_role
from app.api.context import DATABASE_FILE
from app.store.api_db import ApiStore

FULL_60 = (PROTOCOLS_DIR / "full-60.yaml").read_text()

# (method, path, least role or None for public, request options)
ENDPOINTS = [
    ("GET", "/api/v1/health", None, {}),
    ("GET", "/api/v1/version", None, {}),
    ("GET", "/api/v1/system", "viewer", {}),
    ("GET", "/api/v1/auth/whoami", "viewer", {}),
    ("GET", "/api/v1/protocols", "viewer", {}),
    ("GET", "/api/v1/schemas/protocol", "viewer", {}),
    ("GET", "/api/v1/protocols/full-60", "viewer", {}),
    ("GET", "/api/v1/protocols/full-60/revisions", "viewer", {}),
    ("POST", "/api/v1/protocols/validate", "operator", {"content": FULL_60, "headers": {"Content-Type": "text/yaml"}}),
    ("POST", "/api/v1/preflight", "operator", {"json": {"name": "full-60", "points": 1}}),
    ("POST", "/api/v1/protocols", "admin", {"content": FULL_60, "headers": {"Content-Type": "text/yaml"}}),
    ("PUT", "/api/v1/protocols/full-60", "admin", {"content": FULL_60, "headers": {"Content-Type": "text/yaml"}}),
    ("POST", "/api/v1/protocols/no-such/archive", "admin", {}),
    ("GET", "/api/v1/studies", "viewer", {}),
    ("GET", "/api/v1/studies/examples", "viewer", {}),
    ("GET", "/api/v1/studies/no-such", "viewer", {}),
    ("GET", "/api/v1/studies/no-such/members", "viewer", {}),
    ("GET", "/api/v1/studies/no-such/events", "viewer", {}),
    ("POST", "/api/v1/studies", "operator", {"content": "name: matrix", "headers": {"Content-Type": "text/yaml"}}),
    ("DELETE", "/api/v1/studies/no-such", "operator", {}),
    ("GET", "/api/v1/tokens", "admin", {}),
    ("POST", "/api/v1/tokens", "admin", {"json": {"role": "viewer", "label": "matrix"}}),
    ("DELETE", "/api/v1/tokens/999999", "admin", {}),
    ("GET", "/api/v1/audit", "admin", {}),
]
RANK = {role: i for i, role in enumerate(ROLES)}


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    context, tokens = open_context(tmp_path_factory.mktemp("auth"))
    context.allowed_hosts = LOCAL_HOSTS | {"testserver"}  # the name TestClient sends
    app = create_app(context)

    @app.websocket("/api/v1/test-ws")
    async def ws(websocket: WebSocket, principal=Depends(require_role("operator"))):
        await websocket.accept(subprotocol=WS_SUBPROTOCOL)
        await websocket.send_json({"role": principal.role})
        await websocket.close()

    @app.get("/api/v1/test-sse")
    async def sse(principal=Depends(require_role("viewer", stream=True))):
        return {"role": principal.role}

    with TestClient(app) as client:
        yield client, context, tokens
    context.close()


@pytest.mark.parametrize("method,path,least,options", ENDPOINTS, ids=[f"{m} {p}" for m, p, _, _ in ENDPOINTS])
def test_auth_matrix(api, method, path, least, options):
    client, _, tokens = api
    for who in (None, *ROLES):
        headers = {**options.get("headers", {}), **bearer(tokens.get(who))}
        response = client.request(method, path, **{**options, "headers": headers})
        status = response.status_code
        assert status < 500, (who, response.text)
        if least is None:
            assert status == 200
        elif who is None:
            assert status == 401 and response.headers["content-type"] == "application/problem+json"
            assert response.headers["www-authenticate"].startswith("Bearer")
        elif RANK[who] < RANK[least]:
            assert status == 403 and least in response.json()["detail"]
        else:
            assert status not in (401, 403), (who, response.text)


def test_unknown_and_revoked_tokens_are_401(api):
    client, context, _ = api
    assert client.get("/api/v1/protocols", headers=bearer("hmcl_not-a-token")).status_code == 401
    token, info = context.api.create_token("admin", label="short-lived")
    assert client.get("/api/v1/auth/whoami", headers=bearer(token)).json()["role"] == "admin"
    assert client.delete(f"/api/v1/tokens/{info.id}", headers=bearer(token)).json()["revoked_utc"] is not None
    assert client.get("/api/v1/auth/whoami", headers=bearer(token)).status_code == 401


def test_websocket_auth_in_the_handshake(api):
    client, _, tokens = api
    with client.websocket_connect("/api/v1/test-ws", subprotocols=[WS_SUBPROTOCOL, f"bearer.{tokens['operator']}"]) as ws:
        assert ws.accepted_subprotocol == WS_SUBPROTOCOL and ws.receive_json() == {"role": "operator"}
    with client.websocket_connect("/api/v1/test-ws", headers=bearer(tokens["admin"])) as ws:
        assert ws.receive_json() == {"role": "admin"}
    for offered in ([WS_SUBPROTOCOL], [WS_SUBPROTOCOL, f"bearer.{tokens['viewer']}"], [WS_SUBPROTOCOL, "bearer.nope"]):
        with pytest.raises(WebSocketDisconnect) as refused:
            with client.websocket_connect("/api/v1/test-ws", subprotocols=offered):
                pass
        assert refused.value.code == 1008


def test_a_token_in_the_url_is_never_read(api):
    """Issue 15: tokens never in URLs; SSE and WebSockets took ?token= (and logs and histories kept it)."""
    client, _, tokens = api
    assert client.get("/api/v1/test-sse", headers=bearer(tokens["viewer"])).json() == {"role": "viewer"}
    for path in ("/api/v1/test-sse", "/api/v1/protocols"):
        response = client.get(f"{path}?token={tokens['admin']}")
        assert response.status_code == 401 and response.headers["content-type"] == "application/problem+json"
    with pytest.raises(WebSocketDisconnect) as refused:
        with client.websocket_connect(f"/api/v1/test-ws?token={tokens['admin']}"):
            pass
    assert refused.value.code == 1008


def test_streams_answer_only_to_allowed_hosts_and_their_own_origin(api):
    """DNS rebinding: a page of evil.example whose name now resolves to this server sends Host: evil.example."""
    client, _, tokens = api
    viewer = bearer(tokens["viewer"])
    for host in ("evil.example", "evil.example:8000", "127.0.0.2"):
        response = client.get("/api/v1/test-sse", headers={**viewer, "Host": host})
        assert response.status_code == 421, host
        assert response.headers["content-type"] == "application/problem+json"
        assert "HMCL_ALLOWED_HOSTS" in response.json()["detail"]
        with pytest.raises(WebSocketDisconnect) as refused:
            with client.websocket_connect(f"ws://{host}/api/v1/test-ws", headers=bearer(tokens["admin"])):
                pass
        assert refused.value.code == 1008
    assert client.get("/api/v1/test-sse", headers={**viewer, "Host": "localhost:8000"}).status_code == 200
    assert client.get("/api/v1/test-sse", headers={**viewer, "Origin": "http://evil.example"}).status_code == 403
    assert client.get("/api/v1/test-sse", headers={**viewer, "Origin": "http://testserver"}).status_code == 200
    assert client.get("/api/v1/protocols", headers={**viewer, "Host": "evil.example"}).status_code == 200  # not a stream


def test_allowed_hosts_setting():
    assert allowed_hosts("127.0.0.1", {}) == LOCAL_HOSTS
    assert allowed_hosts("10.0.0.5", {}) == LOCAL_HOSTS | {"10.0.0.5"}
    assert allowed_hosts("0.0.0.0", {}) == LOCAL_HOSTS  # every interface is no name: the setting names them
    assert allowed_hosts("0.0.0.0", {"HMCL_ALLOWED_HOSTS": "Rig-PC.lab, [::1]"}) == {"rig-pc.lab", "::1"}
    for bad in ("rig-pc:8000", "http://rig-pc", "a,,b"):
        with pytest.raises(ValueError, match="HMCL_ALLOWED_HOSTS"):
            allowed_hosts("127.0.0.1", {"HMCL_ALLOWED_HOSTS": bad})
    assert [host_name(h) for h in ("LocalHost:80", "[::1]:8000", "::1", "rig")] == ["localhost", "::1", "::1", "rig"]


def test_tokens_are_stored_as_hashes_only(api):
    client, context, tokens = api
    created = client.post("/api/v1/tokens", headers=bearer(tokens["admin"]), json={"role": "operator"}).json()
    database = (context.data_dir / DATABASE_FILE).read_bytes()
    wal = context.data_dir / f"{DATABASE_FILE}-wal"
    stored = database + (wal.read_bytes() if wal.exists() else b"")
    for token in (*tokens.values(), created["token"]):
        assert token.encode() not in stored
    assert client.get("/api/v1/auth/whoami", headers=bearer(created["token"])).json()["role"] == "operator"


def test_every_write_is_audited_with_who_and_status(api):
    client, context, tokens = api
    client.post("/api/v1/protocols/no-such/archive", headers=bearer(tokens["admin"]))
    client.post("/api/v1/protocols/no-such/archive", headers=bearer(tokens["viewer"]))
    client.post("/api/v1/protocols/no-such/archive")
    client.put("/api/v1/protocols/x", content="#" * (2 << 20), headers=bearer(tokens["operator"]))
    client.get("/api/v1/protocols", headers=bearer(tokens["admin"]))
    entries = client.get("/api/v1/audit?limit=5", headers=bearer(tokens["admin"])).json()
    viewer_id = context.api.token_for(tokens["viewer"]).id
    admin_id = context.api.token_for(tokens["admin"]).id
    operator_id = context.api.token_for(tokens["operator"]).id
    assert [(e["method"], e["path"], e["status"], e["token_id"], e["role"], e["count"]) for e in entries[:4]] == [
        # rejected (401, 403) requests are counted at the writer's flush, after the rows stored one by one
        ("POST", "/api/v1/protocols/no-such/archive", 401, None, None, 1),
        ("POST", "/api/v1/protocols/no-such/archive", 403, viewer_id, "viewer", 1),
        ("PUT", "/api/v1/protocols/x", 413, operator_id, "operator", 1),  # refused before any route ran
        ("POST", "/api/v1/protocols/no-such/archive", 404, admin_id, "admin", 1),
    ]
    assert all(e["method"] != "GET" for e in entries)


def test_first_start_admin_token(tmp_path):
    store = ApiStore(tmp_path / DATABASE_FILE)
    store.create_token("viewer", label="made before the first start")
    printed = ensure_admin_token(store, {})
    assert printed is not None and store.token_for(printed).role == "admin"
    assert ensure_admin_token(store, {}) is None  # printed once only
    pinned = secrets.token_urlsafe(32)
    assert ensure_admin_token(store, {"HMCL_ADMIN_TOKEN": pinned}) is None
    assert store.token_for(pinned).role == "admin"
    for weak in ("short", "p" * 40, "abcd" * 12, "correcthorsebatterystaple1"):  # issue 15: length was all it took
        with pytest.raises(ValueError, match="bits of entropy.*at least 128"):
            ensure_admin_token(store, {"HMCL_ADMIN_TOKEN": weak})
    with pytest.raises(sqlite3.IntegrityError):
        store.add_token(pinned, "admin", label="twice", created_by="test")
