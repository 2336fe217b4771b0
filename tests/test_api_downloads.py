"""The download cookie (app/api/routes/downloads.py): what it is, what it authorises, and what it never does."""

import httpx
import pytest

from api_support import bearer
from app.api.routes.downloads import COOKIE, TICKET_S
from long_recording import serve_long_run

DURATION_S = 2.0


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    with serve_long_run(tmp_path_factory.mktemp("downloads"), DURATION_S) as (live, token, run_id, rows):
        yield live, token, run_id, rows


def session(live, token) -> httpx.Response:
    return httpx.post(f"{live.url}/api/v1/downloads/session", headers=bearer(token))


def data(live, run_id, ticket, **headers) -> httpx.Response:
    return httpx.get(f"{live.url}/api/v1/runs/{run_id}/data", params={"format": "csv", "t1": "0.5"},
                     cookies={COOKIE: ticket}, headers=headers)


def test_the_cookie_is_httponly_strict_short_lived_scoped_to_runs_and_not_the_token(served):
    live, token, run_id, _ = served
    assert session(live, None).status_code == 401
    answer = session(live, token)
    assert answer.status_code == 204 and answer.headers["cache-control"] == "no-store"
    cookie = answer.headers["set-cookie"]
    parts = {p.strip().split("=")[0].lower(): p.strip() for p in cookie.split(";")}
    assert "httponly" in parts and parts["samesite"].lower() == "samesite=strict"
    assert parts["path"] == "Path=/api/v1/runs/" and parts["max-age"] == f"Max-Age={TICKET_S}"
    assert "secure" not in parts  # plain http on loopback; set over https
    ticket = answer.cookies[COOKIE]
    assert ticket and token not in cookie


def test_the_cookie_alone_downloads_and_a_page_of_another_site_cannot_use_it(served):
    live, token, run_id, _ = served
    ticket = session(live, token).cookies[COOKIE]
    own = data(live, run_id, ticket, **{"Sec-Fetch-Site": "same-origin"})
    assert own.status_code == 200 and own.headers["content-disposition"] == \
        f'attachment; filename="{run_id}_0-0.5s.csv"'
    rows = [line for line in own.text.splitlines() if not line.startswith("#")]
    assert len(rows) == 1 + 1000  # header, then 0.5 s at 2 kHz
    assert data(live, run_id, ticket).status_code == 200  # no Sec-Fetch-Site: not a browser's cross-site request
    for site in ("cross-site", "same-site"):
        assert data(live, run_id, ticket, **{"Sec-Fetch-Site": site}).status_code == 401
    assert data(live, run_id, "not-a-ticket").status_code == 401
    assert data(live, run_id, token).status_code == 401  # the token itself is no ticket
    assert httpx.get(f"{live.url}/api/v1/runs/{run_id}/events", cookies={COOKIE: ticket}).status_code == 401


def test_a_new_ticket_replaces_the_last_and_a_revoked_token_s_ticket_stops(served, tmp_path):
    live, token, run_id, _ = served
    first = session(live, token).cookies[COOKIE]
    second = session(live, token).cookies[COOKIE]
    assert data(live, run_id, first).status_code == 401 and data(live, run_id, second).status_code == 200
    context = live.server.config.app.state.context
    other, info = context.api.create_token("viewer", label="revoked")
    ticket = session(live, other).cookies[COOKIE]
    assert data(live, run_id, ticket).status_code == 200
    context.api.revoke_token(info.id)
    assert data(live, run_id, ticket).status_code == 401
