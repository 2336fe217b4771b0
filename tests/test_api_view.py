"""`hmcl serve`'s app serves the live view at /view/ behind the viewer role (app/view wired to the run manager)."""

from api_support import PROTOCOLS_DIR
from fastapi.testclient import TestClient

from app.api.app import create_app
from app.api.context import AppContext
from app.runtime.manager import RunManager


def test_live_view_page_needs_a_token_and_opens_with_one(tmp_path):
    context = AppContext.open(tmp_path, protocols_dir=PROTOCOLS_DIR, run_manager=RunManager(tmp_path))
    token = context.api.create_token("viewer", label="test viewer")[0]
    try:
        with TestClient(create_app(context, live_view=True)) as client:
            refused = client.get("/view/")
            assert refused.status_code == 401
            assert refused.headers["content-type"].startswith("application/problem+json")
            assert client.get("/view/?token=not-a-token").status_code == 401
            moved = client.get(f"/view/?token={token}", follow_redirects=False)
            assert moved.status_code == 303 and "hmcl_view_token" in moved.headers["set-cookie"]
            page = client.get("/view/")  # the cookie set above
            assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    finally:
        context.close()
