"""Protocol library over the API: load at start (idempotent), create, revise, revisions, validate, archive, schema."""

import hashlib
import sqlite3

import pytest
import yaml
from fastapi.testclient import TestClient

from api_support import PROTOCOLS_DIR, bearer, open_context
from app.api.app import create_app
from app.api.context import AppContext
from app.engine.protocols.protocol import Protocol

SHIPPED = sorted(p.stem for p in PROTOCOLS_DIR.glob("*.yaml"))
DEMO = """name: demo
description: one partial segment
rig: atraumatic
segments:
  - name: rest
    duration_s: 4
    condition: partial
    hr_bpm: 91
"""
YAML = {"Content-Type": "text/yaml"}


@pytest.fixture()
def api(tmp_path):
    context, tokens = open_context(tmp_path)
    with TestClient(create_app(context)) as client:
        yield client, context, tokens
    context.close()


def test_library_loads_once_and_restarts_add_nothing(tmp_path):
    library = tmp_path / "protocols"
    library.mkdir()
    for name in ("full-60", "partial-91"):
        (library / f"{name}.yaml").write_text((PROTOCOLS_DIR / f"{name}.yaml").read_text())
    (library / "broken.yaml").write_text("name: broken\nrig: sota\nsegments: []\n")
    first = AppContext.open(tmp_path / "data", protocols_dir=library)
    assert first.library_report.added == [("full-60", 1), ("partial-91", 1)]
    assert [path.endswith("broken.yaml") for path, _ in first.library_report.rejected] == [True]
    first.close()
    again = AppContext.open(tmp_path / "data", protocols_dir=library)
    assert again.library_report.added == [] and sorted(again.library_report.unchanged) == ["full-60", "partial-91"]
    again.close()
    edited = (library / "full-60.yaml").read_text().replace("hr_bpm: 60", "hr_bpm: 61")
    (library / "full-60.yaml").write_text(edited)
    third = AppContext.open(tmp_path / "data", protocols_dir=library)
    assert third.library_report.added == [("full-60", 2)]
    assert third.api.revision("full-60").sha256 == hashlib.sha256(edited.encode()).hexdigest()
    third.close()


def test_list_and_get_shipped_protocols(api):
    client, _, tokens = api
    listed = client.get("/api/v1/protocols", headers=bearer(tokens["viewer"])).json()
    assert [p["name"] for p in listed] == SHIPPED
    got = client.get("/api/v1/protocols/full-60", headers=bearer(tokens["viewer"])).json()
    text = (PROTOCOLS_DIR / "full-60.yaml").read_text()
    assert got["yaml"] == text and got["sha256"] == hashlib.sha256(text.encode()).hexdigest()
    assert got["revision"] == 1 and got["duration_s"] == 20.0 and got["rig"] == "atraumatic"
    assert got["protocol"]["segments"][0]["hr_bpm"] == 60.0
    assert got["protocol"]["controller"]["level_law"] == {"kp": 0.5, "ki": 0.1}  # defaults filled in


def test_create_revise_revisions_are_immutable(api):
    client, context, tokens = api
    admin = {**YAML, **bearer(tokens["admin"])}
    created = client.post("/api/v1/protocols", content=DEMO, headers=admin)
    assert created.status_code == 201 and created.headers["location"] == "/api/v1/protocols/demo?revision=1"
    assert created.json()["author"] == f"token:{context.api.token_for(tokens['admin']).id}:test admin"
    assert client.post("/api/v1/protocols", content=DEMO, headers=admin).status_code == 409
    revised_text = DEMO.replace("hr_bpm: 91", "hr_bpm: 120")
    revised = client.put("/api/v1/protocols/demo", json={"yaml": revised_text}, headers=bearer(tokens["admin"]))
    assert revised.status_code == 201 and revised.json()["revision"] == 2
    unchanged = client.put("/api/v1/protocols/demo", content=revised_text, headers=admin)
    assert unchanged.status_code == 200 and unchanged.json()["revision"] == 2
    renamed = client.put("/api/v1/protocols/demo", content=DEMO.replace("name: demo", "name: other"), headers=admin)
    assert renamed.status_code == 422 and renamed.json()["errors"][0]["field"] == "name"
    viewer = bearer(tokens["viewer"])
    first = client.get("/api/v1/protocols/demo?revision=1", headers=viewer).json()
    assert first["yaml"] == DEMO and first["protocol"]["segments"][0]["hr_bpm"] == 91.0
    assert client.get("/api/v1/protocols/demo", headers=viewer).json()["protocol"]["segments"][0]["hr_bpm"] == 120.0
    assert [r["revision"] for r in client.get("/api/v1/protocols/demo/revisions", headers=viewer).json()] == [1, 2]
    missing = client.get("/api/v1/protocols/demo?revision=3", headers=viewer)
    assert missing.status_code == 404 and "no revision 3" in missing.json()["detail"]
    with pytest.raises(sqlite3.IntegrityError, match="immutable"):
        context.api._conn().execute("UPDATE protocol_revisions SET text='x' WHERE name='demo'")
    with pytest.raises(sqlite3.IntegrityError, match="immutable"):
        context.api._conn().execute("DELETE FROM protocol_revisions WHERE name='demo'")


def test_archive_hides_but_keeps_revisions(api):
    client, _, tokens = api
    admin = bearer(tokens["admin"])
    archived = client.post("/api/v1/protocols/hr-steps/archive", headers=admin).json()
    assert archived["archived_utc"] is not None
    assert "hr-steps" not in [p["name"] for p in client.get("/api/v1/protocols", headers=admin).json()]
    every = client.get("/api/v1/protocols?include_archived=true", headers=admin).json()
    assert "hr-steps" in [p["name"] for p in every]
    assert client.get("/api/v1/protocols/hr-steps?revision=1", headers=admin).status_code == 200
    text = (PROTOCOLS_DIR / "hr-steps.yaml").read_text() + "\n# edited\n"
    refused = client.put("/api/v1/protocols/hr-steps", content=text, headers={**YAML, **admin})
    assert refused.status_code == 409 and "archived" in refused.json()["detail"]


def test_validate_reports_line_field_and_range(api):
    client, _, tokens = api
    operator = {**YAML, **bearer(tokens["operator"])}
    ok = client.post("/api/v1/protocols/validate", content=DEMO, headers=operator).json()
    assert ok == {"valid": True, "name": "demo", "rig": "atraumatic", "duration_s": 4.0, "segments": ["rest"],
                  "sha256": hashlib.sha256(DEMO.encode()).hexdigest()}
    bad = client.post("/api/v1/protocols/validate", content=DEMO.replace("hr_bpm: 91", "hr_bpm: 250"),
                      headers=operator)
    assert bad.status_code == 422 and bad.headers["content-type"] == "application/problem+json"
    assert bad.json()["errors"] == [{"field": "segments[0].hr_bpm", "line": 8,
                                     "message": "250 bpm is outside the allowed range 30-220 bpm"}]
    assert client.get("/api/v1/protocols/demo", headers=operator).status_code == 404  # nothing was saved


def test_schema_is_the_protocol_json_schema(api):
    client, _, tokens = api
    schema = client.get("/api/v1/schemas/protocol", headers=bearer(tokens["viewer"])).json()
    assert schema == Protocol.model_json_schema()
    assert set(schema["required"]) == {"name", "rig", "segments"}
    assert yaml.safe_load(DEMO).keys() <= schema["properties"].keys()


def test_openapi_has_examples_security_and_problem_responses(api):
    client, _, _ = api
    spec = client.get("/api/v1/openapi.json").json()
    create = spec["paths"]["/api/v1/protocols"]["post"]
    assert create["x-required-role"] == "admin" and create["security"] == [{"bearer": []}]
    assert set(create["requestBody"]["content"]) == {"text/yaml", "application/json"}
    assert create["responses"]["422"]["content"] == {
        "application/problem+json": {"schema": {"$ref": "#/components/schemas/Problem"}}}
    assert "security" not in spec["paths"]["/api/v1/health"]["get"]
    assert spec["components"]["schemas"]["PreflightRequest"]["examples"]
