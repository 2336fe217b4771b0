"""viser's own port, gated and silent: only requests carrying this start's secret get an answer (issue 15).

viser 1.1.1 serves its page and its WebSocket on its own port with no authentication and no Origin
check, and prints a banner with that port's URL however `verbose` is set (../shared/notes/viser.md
§3.1, §3.5); it has no hook for either. `gated_viser(secret, **kwargs)` builds a viser.ViserServer
(kwargs are its own) while:

- websockets' `serve`, which viser calls on its loop thread during construction (once per port it
  tries), is wrapped so that every request on the port, plain HTTP or WebSocket upgrade, must carry
  the header SECRET_HEADER equal to `secret` (compared in constant time), or it is answered 403 before
  viser sees it; with the header, viser's own request handler runs as before;
- rich's console, which viser prints through, is quiet (`silenced()`; also around `server.stop()`,
  which prints "Server stopped").

The secret is made by `new_secret()` at every start and lives only in this process's memory; the
proxy (app/view/proxy.py) presents it, so a browser, a local user or a DNS-rebinding page reaching the
loopback port directly gets nothing. Constructions are serialised (the wrapper is in place only
while one runs), and one that did not pass through the wrapper raises RuntimeError.
"""

import hmac
import http
import secrets
import threading
from contextlib import contextmanager

import rich
import viser
import websockets.asyncio.server

SECRET_HEADER = "X-Hmcl-View-Secret"
"""Header the proxy sends to viser's port with the per-start secret."""
_construction = threading.Lock()


def new_secret() -> str:
    """A fresh random secret (256 bits, URL-safe text)."""
    return secrets.token_urlsafe(32)


def _checked(secret: str, process_request):
    """A websockets process_request hook: 403 without the secret, else `process_request` (viser's, or None)."""
    expected = secret.encode()

    def gate(connection, request):
        presented = request.headers.get(SECRET_HEADER, "").encode("utf-8", "replace")
        if not hmac.compare_digest(presented, expected):
            return connection.respond(http.HTTPStatus.FORBIDDEN, "this port answers the hmcl server only\n")
        return None if process_request is None else process_request(connection, request)

    return gate


@contextmanager
def silenced():
    """rich's global console prints nothing inside (viser's banner and stop message)."""
    console = rich.get_console()
    quiet, console.quiet = console.quiet, True
    try:
        yield
    finally:
        console.quiet = quiet


def gated_viser(secret: str, **kwargs) -> viser.ViserServer:
    """A started viser.ViserServer(**kwargs) whose port answers only requests with SECRET_HEADER: secret."""
    real_serve = websockets.asyncio.server.serve
    gated = []

    def serve(handler, *args, process_request=None, **serve_kwargs):
        gated.append(True)
        return real_serve(handler, *args, process_request=_checked(secret, process_request), **serve_kwargs)

    with _construction, silenced():
        websockets.asyncio.server.serve = serve
        try:
            server = viser.ViserServer(**kwargs)
        finally:
            websockets.asyncio.server.serve = real_serve
    if not gated:
        with silenced():
            server.stop()
        raise RuntimeError("viser started its port without the secret gate (did viser stop calling "
                           "websockets.asyncio.server.serve?)")
    return server
