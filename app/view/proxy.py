"""The live view on the API's origin: viser's page under /view/ and its WebSocket at /view, both behind the API's auth.

viser is not an ASGI app (it serves its own page and WebSocket on its own loopback port, which answers
only requests carrying the live view's per-start secret, app/view/gate.py), so
`mount_view(app, live_view, require_viewer, ticket_path)` adds three routes to a FastAPI app:

- `POST ticket_path` (an `Authorization: Bearer` token with the viewer role) answers a ticket: a random
  string good for one page load within TICKET_TTL_S. The dashboard asks for one and loads its iframe
  with it, so the token itself never travels in a URL (an iframe cannot send headers).
- `GET /view/` serves viser's single-file client (viser/client/build/index.html, fully offline) to a
  request with an `Authorization: Bearer` header or the session cookie below. `?ticket=<ticket>`
  redeems a ticket (once; an unknown, used or expired one is 401) for a new view session: the cookie
  `hmcl_view_session` (a random id, HttpOnly, SameSite=Strict, Path=/view, Secure over https), answered
  with a 303 redirect to `/view/` without the ticket. A token in the query string is not read.
- `WebSocket /view` (the client derives it from the page URL) takes that cookie (or an
  `Authorization: Bearer` header, for non-browser clients). Without a valid one the handshake is
  refused before it is accepted: HTTP 401 (403 for a token without the viewer role, or an Origin that
  is not the page's host; 421 for a Host the server does not answer to, DNS rebinding) where the ASGI server supports denial responses, else close code 1008. An
  accepted connection is relayed frame by frame to viser, presenting the live view's secret and
  offering only viser's own `viser-v<version>` subprotocol.

Tickets and view sessions are app/api/tickets.py's, under the policies VIEW_TICKETS and VIEW_SESSIONS: a
view session stands for the token that redeemed its ticket, in this process's memory only (at most
MAX_SESSIONS, the oldest forgotten first; a server restart ends them all). `require_viewer(connection)`
is the API's auth (for example `app.api.auth.require_role("viewer")`): called with a starlette
HTTPConnection of an http scope (for the WebSocket, its handshake request) that carries the token as an
`Authorization: Bearer` header; it returns (or awaits to) anything on success and raises HTTPException,
or any exception with a 4xx `status`/`status_code` that the app answers as such, to refuse. The token is
checked again at every ticket, page load, WebSocket handshake, and every REVALIDATE_S while a connection
is open: a revoked token's view is cut (1008).
"""

import asyncio
import inspect
from pathlib import Path

import viser
import websockets
from fastapi import FastAPI, HTTPException, Request, WebSocket, WebSocketDisconnect, WebSocketException
from fastapi.responses import FileResponse, PlainTextResponse, RedirectResponse
from pydantic import BaseModel, Field
from starlette.requests import HTTPConnection

from app.api.auth import LOCAL_HOSTS, REVALIDATE_S, stream_refusal, token_from
from app.api.tickets import TicketPolicy, Tickets

VIEW_PATH = "/view"
"""Where the page (VIEW_PATH + "/") and its WebSocket (VIEW_PATH) live."""
COOKIE = "hmcl_view_session"
"""Cookie of a view session, which the page route sets for the WebSocket handshake."""
TICKET_TTL_S = 30.0
"""How long a ticket may wait for its page load, s."""
MAX_TICKETS = 1024
"""Tickets waiting at most (the oldest is dropped first)."""
MAX_SESSIONS = 256
"""View sessions kept at most (the oldest is forgotten first: its page must sign in again)."""
VIEW_TICKETS = TicketPolicy(lifetime_s=TICKET_TTL_S, single_use=True, one_per_token=False, max_live=MAX_TICKETS)
"""A page load's ticket: once, within TICKET_TTL_S."""
VIEW_SESSIONS = TicketPolicy(lifetime_s=None, single_use=False, one_per_token=False, max_live=MAX_SESSIONS)
"""A view session (the cookie a redeemed ticket opens): until forgotten or the server restarts."""
CLIENT_INDEX = Path(viser.__file__).parent / "client" / "build" / "index.html"
"""viser's whole browser client in one file."""
_PAGE_HEADERS = {"Cache-Control": "no-store", "X-Frame-Options": "SAMEORIGIN", "Referrer-Policy": "no-referrer",
                 "X-Content-Type-Options": "nosniff"}
_DENIAL_EXTENSION = "websocket.http.response"


class ViewTicket(BaseModel):
    """A single-use ticket for one load of the live view's page."""

    ticket: str = Field(description="load /view/?ticket=<ticket> with it, once")
    expires_in_s: float = Field(description="seconds left to use it")


class _Refused(Exception):
    """A handshake refused with this HTTP status."""

    def __init__(self, status: int, reason: str) -> None:
        super().__init__(reason)
        self.status, self.reason = status, reason


def _as_http(connection: HTTPConnection, token: str | None) -> HTTPConnection:
    """The connection as require_viewer sees it: an http scope (a WebSocket handshake is an HTTP request)
    with the token, if any, as its Authorization header, so that a refusal comes as an HTTP status. A token
    that cannot be a header value (not printable ASCII) is left out, so it is refused as missing."""
    scope = dict(connection.scope, type="http")
    if token is not None and token.isascii() and token.isprintable():
        scope["headers"] = [(k, v) for k, v in connection.scope["headers"] if k != b"authorization"]
        scope["headers"].append((b"authorization", f"Bearer {token}".encode("latin-1")))
    return HTTPConnection(scope)


async def _authorise(require_viewer, connection: HTTPConnection, token: str | None) -> None:
    result = require_viewer(_as_http(connection, token))
    if inspect.isawaitable(result):
        await result


def _denied_status(denied: Exception) -> int | None:
    """HTTP status of an auth refusal (HTTPException, or any exception with an int status or status_code)."""
    if isinstance(denied, WebSocketException):
        return 401
    status = getattr(denied, "status_code", getattr(denied, "status", None))
    return status if isinstance(status, int) and 400 <= status < 500 else None


async def _refuse(websocket: WebSocket, status: int, reason: str) -> None:
    if _DENIAL_EXTENSION in websocket.scope.get("extensions", {}):
        await websocket.send_denial_response(PlainTextResponse(reason, status_code=status))
    else:
        await websocket.close(code=1008, reason=reason[:120])


async def _relay(websocket: WebSocket, upstream, still_allowed) -> None:
    """Copy frames both ways until either side closes, or `await still_allowed()` is False (checked every
    REVALIDATE_S)."""

    async def to_viser():
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return
            await upstream.send(message["bytes"] if message.get("bytes") is not None else message["text"])

    async def to_browser():
        async for message in upstream:
            if isinstance(message, bytes):
                await websocket.send_bytes(message)
            else:
                await websocket.send_text(message)

    async def watch_token():
        while await still_allowed():
            await asyncio.sleep(REVALIDATE_S)
        await websocket.close(code=1008, reason="the token was revoked")

    tasks = [asyncio.create_task(to_viser()), asyncio.create_task(to_browser()), asyncio.create_task(watch_token())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)


def _upstream_url(live_view) -> str:
    host = f"[{live_view.host}]" if ":" in live_view.host else live_view.host
    return f"ws://{host}:{live_view.port}"


def mount_view(app: FastAPI, live_view, require_viewer, ticket_path: str = VIEW_PATH + "/ticket",
               allowed_hosts: frozenset[str] = LOCAL_HOSTS) -> None:
    """Add the ticket, page and WebSocket routes of the live view to app (module docstring); its WebSocket answers
    only handshakes sent to one of allowed_hosts from no Origin or that host's (app/api/auth.py stream_refusal)."""
    tickets, sessions = Tickets(VIEW_TICKETS), Tickets(VIEW_SESSIONS)

    @app.post(ticket_path, summary="A single-use ticket for one load of the live view's page (/view/?ticket=...)",
              tags=["view"])
    async def view_ticket(request: Request) -> ViewTicket:
        token = token_from(request)
        await _authorise(require_viewer, request, token)
        return ViewTicket(ticket=tickets.issue(token), expires_in_s=VIEW_TICKETS.lifetime_s)

    @app.get(VIEW_PATH + "/", include_in_schema=False)
    async def view_page(request: Request):
        ticket = request.query_params.get("ticket")
        if ticket is not None:
            token = tickets.redeem(ticket)
            if token is None:
                raise HTTPException(401, "the ticket is unknown, used or expired: ask for a new one")
            await _authorise(require_viewer, request, token)
            session = sessions.issue(token)
            response = RedirectResponse(VIEW_PATH + "/", status_code=303, headers=_PAGE_HEADERS)
            response.set_cookie(COOKIE, session, httponly=True, samesite="strict", path=VIEW_PATH,
                                secure=request.url.scheme == "https")
            return response
        await _authorise(require_viewer, request, sessions.redeem(request.cookies.get(COOKIE)))
        return FileResponse(CLIENT_INDEX, media_type="text/html", headers=_PAGE_HEADERS)

    @app.websocket(VIEW_PATH)
    async def view_socket(websocket: WebSocket):
        try:
            refusal = stream_refusal(websocket, allowed_hosts)
            if refusal is not None:
                raise _Refused(*refusal)
            token = sessions.redeem(websocket.cookies.get(COOKIE))
            try:
                await _authorise(require_viewer, websocket, token)
            except Exception as denied:
                status = _denied_status(denied)
                if status is None:
                    raise
                raise _Refused(status, "forbidden" if status == 403 else "unauthorized") from None
        except _Refused as refused:
            await _refuse(websocket, refused.status, refused.reason)
            return
        offered = [p for p in websocket.scope.get("subprotocols", ()) if p.startswith("viser-v")]
        try:
            upstream = await websockets.connect(_upstream_url(live_view), subprotocols=offered or None,
                                                additional_headers=live_view.upstream_headers, max_size=None,
                                                compression=None, open_timeout=5)
        except (OSError, RuntimeError, websockets.WebSocketException, asyncio.TimeoutError):
            await websocket.close(code=1011, reason="live view unavailable")
            return
        async with upstream:
            await websocket.accept(subprotocol=upstream.subprotocol)
            async def still_allowed() -> bool:
                try:
                    await _authorise(require_viewer, websocket, token)
                except Exception:
                    return False
                return True

            try:
                await _relay(websocket, upstream, still_allowed)
            except (WebSocketDisconnect, websockets.ConnectionClosed):
                pass
