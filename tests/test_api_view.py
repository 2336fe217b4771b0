"""`hmcl serve`'s app serves the live view at /view/ behind the viewer role (app/view wired to the run manager), its
page opened with a single-use ticket, never with the token in a URL (issue 15, item 6)."""


import pytest
from api_support import PROTOCOLS_DIR, bearer
from fastapi.testclient import TestClient

from app.api.app import create_app
from app.api.context import AppContext
from app.runtime.manager import RunManager
from app.view.proxy import COOKIE, TICKET_TTL_S, VIEW_TICKETS

TICKET = "/api/v1/view/ticket"


@pytest.fixture()
def served(tmp_path):
    context = AppContext.open(tmp_path, protocols_dir=PROTOCOLS_DIR, run_manager=RunManager(tmp_path))
    token = context.api.create_token("viewer", label="test viewer")[0]
    try:
        with TestClient(create_app(context, live_view=True)) as client:
            yield client, token, context
    finally:
        context.close()


def test_live_view_page_needs_a_credential_and_never_reads_a_token_in_its_url(served):
    client, token, _ = served
    refused = client.get("/view/")
    assert refused.status_code == 401
    assert refused.headers["content-type"].startswith("application/problem+json")
    assert client.get(f"/view/?token={token}", follow_redirects=False).status_code == 401
    assert client.post(TICKET).status_code == 401
    assert client.get("/view/", headers=bearer(token)).status_code == 200  # a non-browser client's header


def test_a_ticket_opens_the_page_once(served):
    client, token, _ = served
    answer = client.post(TICKET, headers=bearer(token))
    assert answer.status_code == 200 and answer.json()["expires_in_s"] == TICKET_TTL_S == VIEW_TICKETS.lifetime_s
    ticket = answer.json()["ticket"]
    assert token not in ticket and len(ticket) >= 43
    moved = client.get(f"/view/?ticket={ticket}", follow_redirects=False)
    assert moved.status_code == 303 and moved.headers["location"] == "/view/"
    session = moved.cookies[COOKIE]
    assert token not in moved.headers["set-cookie"] and "HttpOnly" in moved.headers["set-cookie"]
    page = client.get("/view/", headers={"cookie": f"{COOKIE}={session}"})
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    client.cookies.clear()
    again = client.get(f"/view/?ticket={ticket}", follow_redirects=False)
    assert again.status_code == 401 and "ticket" in again.json()["detail"]


def test_a_revoked_token_loses_its_ticket_and_its_session(served):
    client, token, context = served
    ticket = client.post(TICKET, headers=bearer(token)).json()["ticket"]
    session = client.get(f"/view/?ticket={client.post(TICKET, headers=bearer(token)).json()['ticket']}",
                         follow_redirects=False).cookies[COOKIE]
    client.cookies.clear()
    context.api.revoke_token(context.api.token_for(token).id)
    assert client.get(f"/view/?ticket={ticket}", follow_redirects=False).status_code == 401
    assert client.get("/view/", headers={"cookie": f"{COOKIE}={session}"}).status_code == 401
