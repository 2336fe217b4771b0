"""API tokens and roles (viewer < operator < admin), and the audit log of every write.

A request authenticates with `Authorization: Bearer <token>`. Browsers cannot set that header on a
WebSocket or an EventSource, so streams may carry the token elsewhere:

- WebSocket: the subprotocol list `["hmcl", "bearer.<token>"]` (JavaScript:
  `new WebSocket(url, ["hmcl", "bearer." + token])`); the server accepts with subprotocol `hmcl`
  (`WS_SUBPROTOCOL`) so the token is never echoed. A `?token=` query parameter works too.
- SSE (and any route that opts in with `query_token=True`): the `?token=` query parameter.
  Query strings land in access logs, so prefer the header wherever the client can set it.

`require_role(role)` (or the route parameter types Viewer, Operator, Admin) is the dependency for
all of these: it reads the token from the connection (Request or WebSocket), answers 401 (no valid token) or 403 (role too low) as problem+json on HTTP,
and on a WebSocket raises WebSocketException 1008 before the handshake is accepted (the server then
refuses the upgrade with HTTP 403). The token lookup is one indexed SQLite read on the event loop,
so authentication never waits for the thread pool (E-stop must not queue behind other requests).

A route that authenticates leaves its Principal in `scope[AUDIT_KEY]` for the audit log (app/api/audit.py).
"""

import math
import os
from collections import Counter
from collections.abc import Callable
from typing import Annotated, NamedTuple

from fastapi import Depends, WebSocketException
from starlette.requests import HTTPConnection

from app.api.problems import ApiProblem
from app.store.api_db import ROLES, ApiStore

ROLE_RANK = {role: rank for rank, role in enumerate(ROLES)}
WS_SUBPROTOCOL = "hmcl"
"""Subprotocol a WebSocket route accepts with (`websocket.accept(subprotocol=WS_SUBPROTOCOL)`)."""
WS_TOKEN_PREFIX = "bearer."
ADMIN_TOKEN_ENV = "HMCL_ADMIN_TOKEN"
MIN_ENV_TOKEN_BITS = 128
"""Least entropy of an HMCL_ADMIN_TOKEN accepted, bits (as estimated by `estimated_bits`)."""
AUDIT_KEY = "hmcl.audit"
"""Scope key of the dict where require_role leaves the request's Principal for the audit log."""


class Principal(NamedTuple):
    """Who a request acts as."""

    token_id: int
    role: str
    label: str

    @property
    def author(self) -> str:
        """How stored records name this caller."""
        return f"token:{self.token_id}:{self.label}" if self.label else f"token:{self.token_id}"


def token_from(connection: HTTPConnection, *, query_token: bool = False) -> str | None:
    """The bearer token of a request or WebSocket handshake (module docstring), or None."""
    scheme, _, credentials = connection.headers.get("authorization", "").partition(" ")
    if scheme.lower() == "bearer" and credentials.strip():
        return credentials.strip()
    websocket = connection.scope["type"] == "websocket"
    if websocket:
        for offered in connection.scope.get("subprotocols", ()):
            if offered.startswith(WS_TOKEN_PREFIX) and len(offered) > len(WS_TOKEN_PREFIX):
                return offered[len(WS_TOKEN_PREFIX):]
    if websocket or query_token:
        return connection.query_params.get("token") or None
    return None


REVALIDATE_S = 0.5
"""How often a live stream re-checks that its token is still valid, s (a revoked token is cut within a second)."""


def same_origin(connection: HTTPConnection) -> bool:
    """False when the request carries an Origin whose host:port is not the Host it was sent to (a page of another
    site, or a DNS-rebinding page, opening a WebSocket or EventSource); True without an Origin (not a browser)."""
    origin = connection.headers.get("origin")
    if origin is None:
        return True
    return origin.partition("://")[2].rstrip("/") == connection.headers.get("host", "")


def _deny(connection: HTTPConnection, status: int, title: str, detail: str) -> Exception:
    if connection.scope["type"] == "websocket":
        return WebSocketException(code=1008, reason=detail[:120])
    headers = {"WWW-Authenticate": 'Bearer realm="hmcl"'} if status == 401 else None
    return ApiProblem(status, "unauthorized" if status == 401 else "forbidden", title, detail, headers=headers)


def require_role(minimum: str, *, query_token: bool = False) -> Callable:
    """Dependency: the caller's Principal if its token holds `minimum` or a higher role; 401/403 otherwise."""
    if minimum not in ROLE_RANK:
        raise ValueError(f"role '{minimum}' is unknown (allowed: {', '.join(ROLES)})")

    async def dependency(connection: HTTPConnection) -> Principal:
        if (connection.scope["type"] == "websocket" or query_token) and not same_origin(connection):
            raise _deny(connection, 403, "Forbidden", "the Origin of this page is not this server")
        token = token_from(connection, query_token=query_token)
        if token is None:
            raise _deny(connection, 401, "Unauthorized", "send a token: Authorization: Bearer <token>")
        info = connection.app.state.context.api.token_for(token)
        if info is None:
            raise _deny(connection, 401, "Unauthorized", "the token is unknown or revoked")
        principal = Principal(info.id, info.role, info.label)
        audit = connection.scope.get(AUDIT_KEY)
        if audit is not None:
            audit["principal"] = principal
        if ROLE_RANK[info.role] < ROLE_RANK[minimum]:
            raise _deny(connection, 403, "Forbidden", f"this needs the {minimum} role or higher; "
                                                      f"the token has {info.role}")
        return principal

    dependency.__name__ = f"require_{minimum}"
    dependency.hmcl_role = minimum
    return dependency


Viewer = Annotated[Principal, Depends(require_role("viewer"))]
"""Route parameter type: a caller with at least the viewer role."""
Operator = Annotated[Principal, Depends(require_role("operator"))]
"""Route parameter type: a caller with at least the operator role."""
Admin = Annotated[Principal, Depends(require_role("admin"))]
"""Route parameter type: an admin."""


def estimated_bits(secret: str) -> float:
    """An upper estimate of a secret's entropy, bits: its length times the smaller of log2 of the alphabet its
    character classes span (lower, upper, digits, other) and its own per-character Shannon entropy. A random
    token (new_token) scores about 220; a word, a repeated pattern or a short string far below 128."""
    if not secret:
        return 0.0
    alphabet = sum(size for test, size in ((str.islower, 26), (str.isupper, 26), (str.isdigit, 10))
                   if any(test(c) for c in secret))
    alphabet += 32 if any(not (c.isascii() and c.isalnum()) for c in secret) else 0
    counts = Counter(secret)
    shannon = -sum(n / len(secret) * math.log2(n / len(secret)) for n in counts.values())
    return len(secret) * min(math.log2(alphabet), shannon)


def ensure_admin_token(api: ApiStore, environ=os.environ) -> str | None:
    """Make sure an admin can log in: returns a new admin token to print once, or None.

    HMCL_ADMIN_TOKEN (at least MIN_ENV_TOKEN_BITS of estimated entropy), when set and not yet stored, is
    stored as an admin token. Otherwise, when the database holds no unrevoked admin token (the first
    start, or every admin token revoked), a random admin token is created and returned; only its
    hash is stored, so it cannot be shown again.
    """
    env_token = environ.get(ADMIN_TOKEN_ENV, "")
    if env_token:
        bits = estimated_bits(env_token)
        if bits < MIN_ENV_TOKEN_BITS:
            raise ValueError(f"{ADMIN_TOKEN_ENV} carries about {bits:.0f} bits of entropy (allowed: at least "
                             f"{MIN_ENV_TOKEN_BITS}; `hmcl token create` or `python -c \"import secrets; "
                             f"print(secrets.token_urlsafe(32))\"` makes one)")
        if not api.has_token(env_token):
            api.add_token(env_token, "admin", label=ADMIN_TOKEN_ENV, created_by="environment")
        return None
    if any(t.role == "admin" and t.revoked_utc is None for t in api.tokens()):
        return None
    token, _ = api.create_token("admin", label="first start", created_by="first start")
    return token
