"""POST /preflight: simulate a protocol unpaced on the simulated rig before running it (app/api/preflight.py)."""

import hashlib

from fastapi import APIRouter, Request

from app.api.auth import Operator
from app.api.library import validate
from app.api.models import FieldProblem, PreflightReport, PreflightRequest
from app.api.preflight import check_duration
from app.api.preflight_worker import WorkerDied
from app.api.problems import ApiProblem, responses
from app.api.routes.protocols import not_found, off_loop, protocol_problem
from app.engine.protocols.protocol import ProtocolError

router = APIRouter(tags=["pre-flight"])


def _invalid(field: str, message: str) -> ApiProblem:
    return ApiProblem(422, "validation", "Invalid request", f"{field}: {message}",
                      errors=[FieldProblem(field=field, message=message)])


@router.post("/preflight", summary="Simulate a protocol (stored or inline) and predict saturations, limit "
                                   "warnings, metrics and a pass/fail verdict",
             responses=responses(401, 403, 413, 422, s404="No such protocol or revision",
                                 s503="The pre-flight worker process died (it restarts on the next request)"))
async def preflight(request: Request, body: PreflightRequest, _: Operator) -> PreflightReport:
    context = request.app.state.context
    if (body.name is None) == (body.yaml is None):
        raise _invalid("body.name", "give exactly one of name (a stored protocol) or yaml (inline)")
    if body.yaml is not None:
        if body.revision is not None:
            raise _invalid("body.revision", "a revision goes with name, not with inline yaml")
        text, revision, field = body.yaml, None, "body.yaml"
        try:
            protocol = await off_loop(request, validate, text)
        except ProtocolError as error:
            raise protocol_problem(error) from None
    else:
        try:
            record, protocol = await off_loop(request, context.library.get, body.name, body.revision)
        except KeyError as error:
            raise not_found(error) from None
        if protocol is None:
            raise ApiProblem(409, "conflict", "Conflict", f"revision {record.revision} of '{record.name}' no "
                             "longer validates; revise the protocol")
        text, revision, field = record.text, record.revision, "body.name"
    too_long = check_duration(protocol)
    if too_long is not None:
        raise _invalid(field, f"duration_s {too_long}")
    try:
        report = await context.preflight.evaluate(
            protocol, revision=revision, sha256=hashlib.sha256(text.encode()).hexdigest(), design=body.design,
            controller=body.controller, seed=body.seed, points=body.points)
    except WorkerDied as error:
        raise ApiProblem(503, "preflight-unavailable", "Service Unavailable", str(error),
                         headers={"Retry-After": "5"}) from None
    return PreflightReport.model_validate(report)
