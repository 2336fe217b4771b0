"""Schemathesis against the OpenAPI document, every operation: no server error, every response as documented.

Property-based requests (valid and invalid, per the schema, its examples first) go over HTTP to a real
uvicorn on 127.0.0.1 with the engine behind it, authenticated as admin. Checks: no 5xx, status code,
content type and body as the OpenAPI document says. So that every operation can be called:

- the protocol library holds the protocols the examples name, each 2 s long, so a run or a pre-flight
  they start ends quickly; the engine tolerates missed deadlines (api_support.TOLERANT);
- after each call a run that `POST /runs` started is aborted, and for the first RUNS_WAITED of them
  waited for, so that as many bodies are accepted (202) on a fresh engine; later starts see 409 while
  an aborted run ends (each start spawns an engine process: ~2 s). A fault that `POST /estop` latched
  is acknowledged;
- every other call to an operation with `{run_id}` names a finished run with a recording (the others
  keep the generated id), so exports, metrics and live changes are fuzzed on real data too;
- a `udp://` driver in a body is pointed at the loopback (no network beyond it);
- `DELETE /tokens/{token_id}` revokes tokens made for the purpose on every other call, and never the
  token the test authenticates with;
- `GET /events` is an endless SSE stream: it is read up to its first event (or the whole error
  answer) with a short timeout, and that response is validated.
"""

import itertools
import tempfile
from collections import defaultdict

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance, response_schema_conformance, status_code_conformance,
)

from api_support import TOLERANT, LiveServer
from app.api.app import create_app
from app.api.context import AppContext
from app.runtime.manager import RunManager

CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance]
PREFIX = "/api/v1"
EXAMPLE_PROTOCOLS = ("partial-91", "full-60", "partial-to-full-step")
"""Protocols the OpenAPI examples of POST /runs and POST /preflight name."""
PROTOCOL = """name: {name}
rig: atraumatic
controller: {{kind: mimo}}
segments:
  - {{name: steady, duration_s: 2, condition: {condition}, hr_bpm: 91, analysis: {{start_s: 1, end_s: 2}}}}
"""
LOOPBACK_RIG = "udp://127.0.0.1:9?insecure-loopback"
"""Where a generated udp:// driver is pointed instead (the discard port: no rig answers, the run faults)."""
SSE_TIMEOUT_S = 10.0
"""Longest wait for the first event of GET /events, s."""
RUN_END_TIMEOUT_S = 60.0
"""Longest wait for a run to end, s."""
RUNS_WAITED = 10
"""Started runs whose end the test waits for (module docstring)."""


class Served:
    """The server, the admin token of the test, a finished run, and what each operation has been given."""

    def __init__(self, live: LiveServer, context: AppContext, token: str) -> None:
        self.live, self.context, self.token = live, context, token
        self.token_id = context.api.token_for(token).id
        self.calls = defaultdict(itertools.count)
        self.runs_waited = 0
        manager = context.run_manager
        self.finished_run = manager.start(PROTOCOL.format(name="finished", condition="partial"), paced=False)
        assert manager.wait(self.finished_run, RUN_END_TIMEOUT_S)

    @property
    def headers(self) -> dict:
        return {"Authorization": f"Bearer {self.token}"}

    def prepare(self, case) -> None:
        """Point path parameters at real objects on every other call (module docstring); keep a run's rig
        driver on the loopback."""
        if isinstance(case.body, dict) and str(case.body.get("driver", "")).startswith("udp://"):
            case.body["driver"] = LOOPBACK_RIG
        every_other = next(self.calls[(case.method, case.path)]) % 2 == 0
        parameters = case.path_parameters or {}
        if "run_id" in parameters and every_other:
            parameters["run_id"] = self.finished_run
        if "token_id" in parameters and (every_other or _may_name(parameters["token_id"], self.token_id)):
            parameters["token_id"] = self.context.api.create_token("viewer", label="to revoke")[1].id

    def settle(self) -> None:
        """After a call: abort a run it started (and wait for the first RUNS_WAITED), acknowledge a latched fault."""
        manager = self.context.run_manager
        run = manager.reader()
        if run.active:
            try:
                manager.abort("schemathesis")
            except LookupError:  # it ended meanwhile
                pass
            if self.runs_waited < RUNS_WAITED:
                self.runs_waited += 1
                assert run.wait(RUN_END_TIMEOUT_S), f"run {run.run_id} did not end"
        if manager.latched_fault is not None or manager.system_state()["estop"]:
            manager.acknowledge("schemathesis")


def _may_name(value, token_id: int) -> bool:
    """Whether a generated path value could reach the server as this token id (a number, or its text)."""
    try:
        return float(str(value).strip()) == token_id
    except ValueError:
        return False


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    data_dir, protocols = tmp_path_factory.mktemp("schemathesis"), tmp_path_factory.mktemp("protocols")
    for name in EXAMPLE_PROTOCOLS:
        condition = "full" if name.startswith("full") else "partial"
        (protocols / f"{name}.yaml").write_text(PROTOCOL.format(name=name, condition=condition))
    manager = RunManager(data_dir, policy=TOLERANT)
    context = AppContext.open(data_dir, protocols_dir=protocols, run_manager=manager)
    assert not context.library_report.rejected
    token = context.api.create_token("admin", label="schemathesis")[0]
    with LiveServer(context) as live:
        yield Served(live, context, token)
    context.close()


def _openapi_document() -> dict:
    """The OpenAPI document the server serves, built from the application itself (a function of the code alone:
    the data directory it is opened on is thrown away)."""
    with tempfile.TemporaryDirectory() as data_dir:
        context = AppContext.open(data_dir)
        try:
            return create_app(context).openapi()
        finally:
            context.close()


# Loaded at import, as schemathesis documents for pytest (its `pytest.from_fixture` reads pytest internals that
# pytest 9.2 removed); the calls still go to the live server of the `served` fixture.
schema = schemathesis.openapi.from_dict(_openapi_document())


def call_event_stream(case, served: Served) -> httpx.Response:
    """GET /events read up to its first event (the status), or its whole answer if it is an error."""
    request = case.as_transport_kwargs(base_url=served.live.url, headers=served.headers)
    with httpx.Client(timeout=SSE_TIMEOUT_S) as client:
        with client.stream(request["method"], request["url"], params=request.get("params"),
                           headers=request.get("headers"), cookies=request.get("cookies")) as streamed:
            body = b""
            for piece in streamed.iter_bytes():
                body += piece
                if streamed.status_code == 200 and b"\n\n" in body:
                    break
    response = httpx.Response(streamed.status_code, headers=streamed.headers, content=body, request=streamed.request)
    response.elapsed = streamed.elapsed
    return response


@schema.parametrize()
@settings(max_examples=10, deadline=None, suppress_health_check=list(HealthCheck))
def test_openapi_conformance(case, served):
    served.prepare(case)
    try:
        if (case.method, case.path) == ("GET", f"{PREFIX}/events"):
            response = call_event_stream(case, served)
            case.validate_response(response, checks=CHECKS)
            if response.status_code == 200:
                assert response.text.startswith("event: status")
        else:
            case.call_and_validate(base_url=served.live.url, headers=served.headers, checks=CHECKS)
    finally:
        served.settle()
    assert served.context.api.token_for(served.token) is not None, "the test's own token was revoked"
