"""Schemathesis against the OpenAPI document: no server error, and every response as documented.

Property-based requests (valid and invalid, per the schema) go in-process (ASGI) to an app with a run
manager on a temporary data directory, authenticated as admin. Checks: no 5xx, status code, content
type and body as the OpenAPI document says. Left out: `POST /runs` (its documented examples start real
engine runs), `POST /preflight` (each valid example simulates a protocol: the pre-flight tests cover
it), `GET /events` (an endless SSE stream) and `DELETE /tokens/{token_id}` (it could revoke the token
the test authenticates with).
"""

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance, response_schema_conformance, status_code_conformance,
)

from api_support import PROTOCOLS_DIR
from app.api.app import create_app
from app.api.context import AppContext
from app.runtime.manager import RunManager

CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance]


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    data_dir = tmp_path_factory.mktemp("schemathesis")
    context = AppContext.open(data_dir, protocols_dir=PROTOCOLS_DIR, run_manager=RunManager(data_dir))
    token = context.api.create_token("admin", label="schemathesis")[0]
    yield create_app(context), token
    context.close()


@pytest.fixture(scope="module")
def api_schema(served):
    app, _ = served
    schema = schemathesis.openapi.from_asgi("/api/v1/openapi.json", app)
    return (schema.exclude(path_regex=r"^/api/v1/(events|preflight|tokens/\{token_id\})$")
            .exclude(method="POST", path="/api/v1/runs"))


schema = schemathesis.pytest.from_fixture("api_schema")


@schema.parametrize()
@settings(max_examples=10, deadline=None, suppress_health_check=list(HealthCheck))
def test_openapi_conformance(case, served):
    _, token = served
    case.call_and_validate(headers={"Authorization": f"Bearer {token}"}, checks=CHECKS)
