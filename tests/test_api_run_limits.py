"""What a run may be started with: a driver of the server's allow-list only, a protocol that is not archived
(issue 15, item 13)."""

from fastapi.testclient import TestClient

from api_support import bearer
from app.api.app import create_app
from app.api.context import AppContext
from app.runtime.manager import RunManager

RIG = "udp://127.0.0.1:9?insecure-loopback"


def _client(tmp_path, allowed=()):
    context = AppContext.open(tmp_path, run_manager=RunManager(tmp_path), protocols_dir="protocols",
                              allowed_drivers=allowed)
    return TestClient(create_app(context)), context, context.api.create_token("operator")[0]


def test_a_run_names_only_a_driver_the_server_allows(tmp_path):
    client, context, token = _client(tmp_path)
    response = client.post("/api/v1/runs", json={"protocol": "partial-91", "driver": RIG}, headers=bearer(token))
    assert response.status_code == 422
    assert response.json()["errors"][0]["field"] == "body.driver" and "allowed: sim" in response.json()["detail"]
    assert context.runs.runs() == []
    assert context.run_drivers == ("sim",)
    context.close()
    other = AppContext.open(tmp_path / "b", allowed_drivers=(RIG, "sim"))
    assert other.run_drivers == ("sim", RIG)
    other.close()


def test_an_archived_protocol_refuses_to_start(tmp_path):
    client, context, token = _client(tmp_path)
    context.library.archive("partial-91")
    response = client.post("/api/v1/runs", json={"protocol": "partial-91"}, headers=bearer(token))
    assert response.status_code == 409 and response.json()["type"].endswith("protocol-archived")
    assert context.runs.runs() == []
    context.close()
