"""The E-stop's own lane: `POST /api/v1/estop` presses the E-stop before anything else sees the request.

`EstopFirst` is the outermost ASGI middleware. For a request to ESTOP_PATH it authenticates the bearer
token from memory (`ApiStore.known_token`: a hash and a dict look-up, no file, no await) and, for any
role, calls `RunManager.estop(author)` at once, whose first statement sets the shared flag the engine
reads every step. Only then does the request go on through the audit log, the body guard and the
route, which answers (and, for a token this process had not yet seen, presses the E-stop itself
after its own look-up). So the flag never waits for the audit insert, the body read, FastAPI's
dependency solving or the response. What it still waits for is the event loop reaching the request:
on a saturated 2-core machine that wait, not the app's own work, is the E-stop's latency
(benchmarks/estop_load.py; its noise-floor phase shows the same presses without the load).

An E-stop with no token or an unknown or revoked one sets nothing and is answered 401 like any
request: the E-stop on the network is the lab's second button, not the mushroom on the rig (the
rig's own E-stop input trips the supervisor without any network, app/engine/execution/safety.py),
and an open one would let anyone who reaches the port stop a run. `scope[PRESSED_KEY]` tells the
route the lane pressed it (the press's command id, which the route answers with).
"""

from app.api.auth import Principal, token_from
from starlette.requests import HTTPConnection

PRESSED_KEY = "hmcl.estop_pressed"
"""Scope key holding the press's command id once the lane has pressed the E-stop for this request."""


class EstopFirst:
    """ASGI middleware: presses the E-stop for an authenticated `POST path` before the rest of the app runs."""

    def __init__(self, app, path: str) -> None:
        self.app, self.path = app, path

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http" and scope["method"] == "POST" and scope["path"] == self.path:
            context = scope["app"].state.context
            if context.run_manager is not None:
                token = token_from(HTTPConnection(scope))
                info = context.api.known_token(token) if token else None
                if info is not None:
                    scope[PRESSED_KEY] = context.run_manager.estop(Principal(info.id, info.role, info.label).author)
        await self.app(scope, receive, send)
