"""A small typed Python client of the hmcl REST API (httpx), for scripts and tests.

    from app.client import HmclClient
    with HmclClient("http://127.0.0.1:8000", token) as hmcl:
        for p in hmcl.protocols():
            print(p.name, p.revision, p.duration_s)
        report = hmcl.preflight(name="partial-to-full-step")
        print(report.verdict, report.reasons)
        run_id = hmcl.start_run("partial-91").run_id
        for message in hmcl.stream(signals=["sensor_p_lv_mmHg"], rate_hz=10):
            if message["type"] == "data":
                print(message["t_s"][-1], message["signals"]["sensor_p_lv_mmHg"][-1])
                break
        run = hmcl.wait_for_run(run_id)
        t, columns = hmcl.data(run_id, signals=["sensor_p_lv_mmHg"])

Every method returns the API's own response models (app/api/models.py, app/api/run_models.py); an
error response raises ApiError carrying the problem details.
"""

import io
import json
import time
from collections.abc import Iterator, Sequence
from typing import Any
from urllib.parse import urlencode

import httpx
import pyarrow.parquet as pq

from app.api.auth import WS_SUBPROTOCOL, WS_TOKEN_PREFIX
from app.api.models import (
    AuditOut, PreflightReport, Problem, ProtocolRevision, ProtocolSummary, SystemState, TokenCreated, TokenOut,
    ValidationResult, Version, Whoami,
)
from app.api.run_models import (
    Acknowledged, BeatMetrics, EstopAccepted, EventOut, RunAccepted, RunChanges, RunCommand, RunDetail, RunSummary,
    SegmentMetrics,
)
from app.engine.execution.run_state import TERMINAL_STATES

API_PREFIX = "/api/v1"
YAML_MEDIA_TYPE = "text/yaml"


class ApiError(Exception):
    """An error response: its status and RFC 9457 problem details."""

    def __init__(self, problem: Problem) -> None:
        self.problem = problem
        self.status = problem.status
        fields = "; ".join(f"{e.field}: {e.message}" for e in problem.errors or ())
        super().__init__(f"{problem.status} {problem.title}: {problem.detail}" + (f" [{fields}]" if fields else ""))


class HmclClient:
    """Client of one hmcl server at base_url, authenticated with an API token."""

    def __init__(self, base_url: str, token: str | None = None, *, timeout_s: float = 30.0,
                 transport: httpx.BaseTransport | None = None) -> None:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._base_url, self._token = base_url.rstrip("/"), token
        self._http = httpx.Client(base_url=base_url.rstrip("/") + API_PREFIX, headers=headers, timeout=timeout_s,
                                  transport=transport)

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> "HmclClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _request(self, method: str, path: str, **kwargs) -> Any:
        return self._response(method, path, **kwargs).json()

    def _response(self, method: str, path: str, **kwargs) -> httpx.Response:
        response = self._http.request(method, path, **kwargs)
        if response.status_code >= 400:
            try:
                problem = Problem.model_validate(response.json())
            except ValueError:
                problem = Problem(title=response.reason_phrase, status=response.status_code, detail=response.text)
            raise ApiError(problem)
        return response

    # System and auth.

    def health(self) -> bool:
        """True when the server answers its health check."""
        return self._request("GET", "/health")["status"] == "ok"

    def version(self) -> Version:
        return Version.model_validate(self._request("GET", "/version"))

    def system(self) -> SystemState:
        return SystemState.model_validate(self._request("GET", "/system"))

    def whoami(self) -> Whoami:
        return Whoami.model_validate(self._request("GET", "/auth/whoami"))

    def tokens(self) -> list[TokenOut]:
        return [TokenOut.model_validate(t) for t in self._request("GET", "/tokens")]

    def create_token(self, role: str, label: str = "") -> TokenCreated:
        """A new token (admin); its text is in `.token`, shown this once."""
        return TokenCreated.model_validate(self._request("POST", "/tokens", json={"role": role, "label": label}))

    def revoke_token(self, token_id: int) -> TokenOut:
        return TokenOut.model_validate(self._request("DELETE", f"/tokens/{token_id}"))

    def audit(self, limit: int = 100) -> list[AuditOut]:
        return [AuditOut.model_validate(a) for a in self._request("GET", "/audit", params={"limit": limit})]

    # Protocols.

    def protocols(self, *, include_archived: bool = False) -> list[ProtocolSummary]:
        params = {"include_archived": "true"} if include_archived else {}
        return [ProtocolSummary.model_validate(p) for p in self._request("GET", "/protocols", params=params)]

    def protocol(self, name: str, revision: int | None = None) -> ProtocolRevision:
        """A protocol's revision (the latest when None)."""
        params = {"revision": revision} if revision is not None else {}
        return ProtocolRevision.model_validate(self._request("GET", f"/protocols/{name}", params=params))

    def revisions(self, name: str) -> list[ProtocolSummary]:
        return [ProtocolSummary.model_validate(p) for p in self._request("GET", f"/protocols/{name}/revisions")]

    def protocol_schema(self) -> dict:
        """The JSON Schema of a protocol document."""
        return self._request("GET", "/schemas/protocol")

    def validate_protocol(self, yaml_text: str) -> ValidationResult:
        """Validate without saving; ApiError 422 lists line, field and message of each problem."""
        return ValidationResult.model_validate(self._request("POST", "/protocols/validate", content=yaml_text.encode(),
                                                             headers={"Content-Type": YAML_MEDIA_TYPE}))

    def create_protocol(self, yaml_text: str) -> ProtocolRevision:
        return ProtocolRevision.model_validate(self._request("POST", "/protocols", content=yaml_text.encode(),
                                                             headers={"Content-Type": YAML_MEDIA_TYPE}))

    def revise_protocol(self, name: str, yaml_text: str) -> ProtocolRevision:
        return ProtocolRevision.model_validate(self._request("PUT", f"/protocols/{name}", content=yaml_text.encode(),
                                                             headers={"Content-Type": YAML_MEDIA_TYPE}))

    def archive_protocol(self, name: str) -> ProtocolSummary:
        return ProtocolSummary.model_validate(self._request("POST", f"/protocols/{name}/archive"))

    # Pre-flight.

    def preflight(self, *, name: str | None = None, revision: int | None = None, yaml: str | None = None,
                  design: str | None = None, controller: str | None = None, seed: int | None = None,
                  points: int = 2000) -> PreflightReport:
        """Simulate a stored (name, revision) or inline (yaml) protocol and return the pre-flight report."""
        body = {"name": name, "revision": revision, "yaml": yaml, "design": design, "controller": controller,
                "seed": seed, "points": points}
        return PreflightReport.model_validate(self._request(
            "POST", "/preflight", json={k: v for k, v in body.items() if v is not None}))

    # Runs.

    def start_run(self, protocol: str, revision: int | None = None, *, design: str | None = None,
                  controller: str | None = None, seed: int | None = None, driver: str | None = None, notes: str = "",
                  paced: bool = True) -> RunAccepted:
        """Start a run of a stored protocol revision (operator); ApiError 409 while another is active or a fault
        is latched."""
        body = {"protocol": protocol, "revision": revision, "design": design, "controller": controller, "seed": seed,
                "driver": driver, "notes": notes, "paced": paced}
        return RunAccepted.model_validate(self._request("POST", "/runs",
                                                        json={k: v for k, v in body.items() if v is not None}))

    def run(self, run_id: str) -> RunDetail:
        return RunDetail.model_validate(self._request("GET", f"/runs/{run_id}"))

    def wait_for_run(self, run_id: str, timeout_s: float = 300.0, poll_s: float = 0.2) -> RunDetail:
        """Poll the run until it is in a terminal state (stopped, aborted, faulted); TimeoutError after timeout_s."""
        deadline = time.monotonic() + timeout_s
        while True:
            run = self.run(run_id)
            if run.state in {s.value for s in TERMINAL_STATES} and not run.active:
                return run
            if time.monotonic() > deadline:
                raise TimeoutError(f"run {run_id} is still {run.state} after {timeout_s:g} s")
            time.sleep(poll_s)

    def runs(self, *, state: str | None = None, protocol: str | None = None, created_from: str | None = None,
             created_to: str | None = None, limit: int = 100) -> list[RunSummary]:
        params = {"state": state, "protocol": protocol, "created_from": created_from, "created_to": created_to,
                  "limit": limit}
        return [RunSummary.model_validate(r) for r in self._request(
            "GET", "/runs", params={k: v for k, v in params.items() if v is not None})]

    def stop(self, run_id: str) -> RunCommand:
        return RunCommand.model_validate(self._request("POST", f"/runs/{run_id}/stop"))

    def abort(self, run_id: str) -> RunCommand:
        return RunCommand.model_validate(self._request("POST", f"/runs/{run_id}/abort"))

    def estop(self) -> EstopAccepted:
        """E-stop (any role): the engine goes to its safe state at its next step."""
        return EstopAccepted.model_validate(self._request("POST", "/estop"))

    def acknowledge(self) -> Acknowledged:
        return Acknowledged.model_validate(self._request("POST", "/faults/acknowledge"))

    def change(self, run_id: str, **values) -> RunChanges:
        """Live change of the active run: any field of RunPatch (hr_bpm=, pump_speed_rpm=, contractility=,
        systemic_resistance=, condition=, pressure_pole_rad_s=)."""
        return RunChanges.model_validate(self._request("PATCH", f"/runs/{run_id}", json=values))

    def metrics(self, run_id: str) -> list[SegmentMetrics]:
        return [SegmentMetrics.model_validate(m) for m in self._request("GET", f"/runs/{run_id}/metrics")]

    def beats(self, run_id: str, last: int = 1000) -> list[BeatMetrics]:
        """Per-beat metrics of a finished run (the last `last` beats), from its recording."""
        return [BeatMetrics.model_validate(b) for b in self._request("GET", f"/runs/{run_id}/beats",
                                                                     params={"last": last})]

    def events(self, run_id: str, kind: str | None = None, after_id: int = 0) -> list[EventOut]:
        """The run's events (with id > after_id), optionally of one kind."""
        params = {"kind": kind} if kind else {}
        if after_id:
            params["after_id"] = after_id
        return [EventOut.model_validate(e) for e in self._request("GET", f"/runs/{run_id}/events", params=params)]

    def export(self, run_id: str, fmt: str = "parquet", *, signals: Sequence[str] | None = None,
               t0: float | None = None, t1: float | None = None, every: int = 1) -> bytes:
        """The export file of a run's recording (csv, parquet, mat or h5) as bytes."""
        params = {"format": fmt, "signals": ",".join(signals) if signals else None, "t0": t0, "t1": t1,
                  "every": every}
        return self._response("GET", f"/runs/{run_id}/data",
                              params={k: v for k, v in params.items() if v is not None}).content

    def data(self, run_id: str, *, signals: Sequence[str] | None = None, t0: float | None = None,
             t1: float | None = None, every: int = 1, dataframe: bool = False):
        """A run's recorded signals in clinical units: {column: numpy array} (the time column first), or a pandas
        DataFrame with dataframe=True (pandas must be installed). Fetched as Parquet."""
        table = pq.read_table(io.BytesIO(self.export(run_id, "parquet", signals=signals, t0=t0, t1=t1, every=every)))
        if dataframe:
            return table.to_pandas()
        return {name: table.column(name).to_numpy() for name in table.column_names}

    def stream(self, *, signals: Sequence[str] | None = None, rate_hz: float = 10.0, sample_hz: float = 200.0,
               timeout_s: float = 10.0) -> Iterator[dict]:
        """Iterate over the messages of the live telemetry WebSocket (app/api/routes/streams.py), as dicts."""
        from websockets.exceptions import ConnectionClosedOK
        from websockets.sync.client import connect

        query = {"rate_hz": rate_hz, "sample_hz": sample_hz, **({"signals": ",".join(signals)} if signals else {})}
        url = f"{self._base_url.replace('http', 'ws', 1)}{API_PREFIX}/stream?{urlencode(query)}"
        subprotocols = [WS_SUBPROTOCOL, f"{WS_TOKEN_PREFIX}{self._token}"] if self._token else None
        with connect(url, subprotocols=subprotocols, open_timeout=timeout_s) as socket:
            while True:
                try:
                    yield json.loads(socket.recv(timeout=timeout_s))
                except ConnectionClosedOK:
                    return
