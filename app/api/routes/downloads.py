"""Downloads the browser saves itself: a short-lived download cookie in place of the token (any role).

A link (`<a href download>`) cannot send an Authorization header, and a token in its URL would stay in the
history and the access log. So the dashboard, signed in with its token, asks `POST /downloads/session` just before
a download and is answered with the cookie `hmcl_download` (HttpOnly: no script reads it; SameSite=Strict: no page
of another site sends it; Path: the API's runs/, of which only the data export reads it; Max-Age TICKET_S; Secure over https). The cookie holds a random
ticket, never the token: app/api/tickets.py keeps ticket -> token in memory under DOWNLOAD_TICKETS, one ticket per
token (a new one replaces the last). `DownloadViewer`, the dependency of `GET /runs/{id}/data`, takes the header first; without
it, an unexpired ticket stands for its token, which is then checked like a header token (a revoked token's
ticket is refused at once). A request that says it comes from another site (Sec-Fetch-Site: cross-site or
same-site) is never authorised by the cookie.
"""

from typing import Annotated

from fastapi import APIRouter, Depends, Request, Response
from starlette.requests import HTTPConnection

from app.api.auth import Principal, Viewer, require_role
from app.api.problems import responses
from app.api.tickets import TicketPolicy, Tickets

router = APIRouter(tags=["runs"])

COOKIE = "hmcl_download"
"""Name of the download cookie."""
TICKET_S = 300
"""Lifetime of a download ticket and its cookie, s (the dashboard asks for a new one before every download)."""
_BROWSER_OWN = frozenset({"same-origin", "none"})
"""Sec-Fetch-Site values of a page of this server, or of the user's own navigation (typed, bookmarked)."""


DOWNLOAD_TICKETS = TicketPolicy(lifetime_s=TICKET_S, single_use=False, one_per_token=True, max_live=1024)
"""A download cookie's ticket: any number of requests within TICKET_S, one per token (a new one replaces the last)."""


def tickets_of(connection: HTTPConnection) -> Tickets:
    """The app's download tickets (made at the first use)."""
    state = connection.app.state
    if not hasattr(state, "download_tickets"):
        state.download_tickets = Tickets(DOWNLOAD_TICKETS)
    return state.download_tickets


_require_viewer = require_role("viewer")


async def _viewer_by_header_or_cookie(request: Request) -> Principal:
    ticket = request.cookies.get(COOKIE)
    own_site = request.headers.get("sec-fetch-site", "none") in _BROWSER_OWN
    if "authorization" not in request.headers and ticket and own_site:
        token = tickets_of(request).redeem(ticket)
        if token is not None and token.isascii() and token.isprintable():
            headers = [*request.scope["headers"], (b"authorization", f"Bearer {token}".encode("latin-1"))]
            return await _require_viewer(HTTPConnection(dict(request.scope, headers=headers)))
    return await _require_viewer(request)


DownloadViewer = Annotated[Principal, Depends(_viewer_by_header_or_cookie)]
"""Route parameter type: a viewer (or higher) by the Authorization header or by the download cookie."""


@router.post("/downloads/session", status_code=204, summary="Set the short-lived download cookie (HttpOnly, "
             "SameSite=Strict) that lets the browser's own download of an export authenticate",
             responses=responses(401))
async def download_session(request: Request, _: Viewer) -> Response:
    scheme, _sep, token = request.headers.get("authorization", "").partition(" ")
    response = Response(status_code=204, headers={"Cache-Control": "no-store"})
    runs_path = request.url.path.removesuffix("downloads/session") + "runs/"
    response.set_cookie(COOKIE, tickets_of(request).issue(token.strip()), max_age=TICKET_S, path=runs_path,
                        httponly=True, samesite="strict", secure=request.url.scheme == "https")
    return response
