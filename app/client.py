"""A small typed Python client of the hmcl REST API (httpx), for scripts and tests.

    from app.client import HmclClient
    with HmclClient("http://127.0.0.1:8000", token) as hmcl:
        for p in hmcl.protocols():
            print(p.name, p.revision, p.duration_s)
        report = hmcl.preflight(name="partial-to-full-step")
        print(report.verdict, report.reasons)

Every method returns the API's own response models (app/api/models.py); an error response raises
ApiError carrying the problem details.
"""

from typing import Any

import httpx

from app.api.models import (
    AuditOut, PreflightReport, Problem, ProtocolRevision, ProtocolSummary, SystemState, TokenCreated, TokenOut,
    ValidationResult, Version, Whoami,
)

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
        self._http = httpx.Client(base_url=base_url.rstrip("/") + API_PREFIX, headers=headers, timeout=timeout_s,
                                  transport=transport)

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> "HmclClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _request(self, method: str, path: str, **kwargs) -> Any:
        response = self._http.request(method, path, **kwargs)
        if response.status_code >= 400:
            try:
                problem = Problem.model_validate(response.json())
            except ValueError:
                problem = Problem(title=response.reason_phrase, status=response.status_code, detail=response.text)
            raise ApiError(problem)
        return response.json()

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
