"""Protocols: list, get (latest or ?revision=N), revisions, create, revise, validate, archive, JSON Schema.

A protocol body is its YAML document: `Content-Type: text/yaml` (or application/yaml) with the text,
or `application/json` with `{"yaml": "..."}`. Revisions are immutable and numbered from 1; each has
the SHA-256 of its text. Creating and revising need the admin role, validating the operator role.

Parsing and validating run in one worker thread of their own (`off_loop`), never on the event loop, so
an E-stop never waits behind a protocol; a text over MAX_PROTOCOL_BYTES is 413, one nested deeper than
MAX_NESTING_DEPTH or with more than MAX_SEGMENTS segments 422 (app/engine/protocols/protocol.py).
"""

import functools
import hashlib
import json

import anyio
from fastapi import APIRouter, Query, Request, Response
from pydantic import ValidationError

from app.api.auth import Admin, Operator, Viewer
from app.api.library import validate
from app.api.models import FieldProblem, ProtocolRevision, ProtocolSummary, ProtocolText, ValidationResult
from app.api.problems import ApiProblem, responses
from app.engine.protocols.protocol import Protocol, ProtocolError, ProtocolTooLarge
from app.store.api_db import Conflict, RevisionRecord

router = APIRouter(tags=["protocols"])

YAML_MEDIA_TYPES = ("text/yaml", "application/yaml", "application/x-yaml", "text/x-yaml")
_EXAMPLE_YAML = """name: demo-step
description: Partial to full support at t = 5 s, 91 bpm
rig: atraumatic
controller: {kind: mimo}
segments:
  - {name: partial, duration_s: 5, condition: partial, hr_bpm: 91, analysis: {start_s: 1, end_s: 5}}
  - {name: full, duration_s: 5, condition: full, hr_bpm: 91, analysis: {start_s: 1, end_s: 5}}
"""
YAML_BODY = {"requestBody": {"required": True, "content": {
    **{media: {"schema": {"type": "string"}, "example": _EXAMPLE_YAML} for media in YAML_MEDIA_TYPES[:1]},
    "application/json": {"schema": ProtocolText.model_json_schema(), "example": {"yaml": _EXAMPLE_YAML}},
}}}
"""OpenAPI request body of the routes that take a protocol document."""
LANES = {"parse": 1, "safety": 1}
"""Worker threads of each lane of off_loop: `parse` parses protocols (CPU-bound under the GIL, so more threads
would only take more turns from the event loop); `safety` acknowledges faults, so that an acknowledge never
queues behind the shared thread pool (exports, recordings, the store) or a protocol parse."""


async def off_loop(request: Request, function, *args, lane: str = "parse", **kwargs):
    """function(*args, **kwargs) in a worker thread of the app's lane (LANES), off the event loop."""
    state = request.app.state
    if getattr(state, "lanes", None) is None:  # made in the event loop that uses them
        state.lanes = {name: anyio.CapacityLimiter(threads) for name, threads in LANES.items()}
    return await anyio.to_thread.run_sync(functools.partial(function, *args, **kwargs), limiter=state.lanes[lane])


async def protocol_text(request: Request) -> str:
    """The protocol YAML of a request body (module docstring); 415/422 problems otherwise."""
    media = request.headers.get("content-type", "").split(";")[0].strip().lower()
    body = await request.body()
    if media in YAML_MEDIA_TYPES:
        try:
            text = body.decode("utf-8")
        except UnicodeDecodeError as error:
            raise ApiProblem(422, "validation", "Invalid request", "the body is not UTF-8 text",
                             errors=[FieldProblem(field="body", message=f"not UTF-8 at byte {error.start}")]) from None
    elif media == "application/json":
        try:
            text = ProtocolText.model_validate(json.loads(body)).yaml
        except ValidationError as error:
            errors = [FieldProblem(field=".".join(["body", *map(str, e["loc"])]),
                                   message="unknown field" if e["type"] == "extra_forbidden" else e["msg"])
                      for e in error.errors()]
            raise ApiProblem(422, "validation", "Invalid request", "the body must be {\"yaml\": \"...\"}",
                             errors=errors) from None
    else:
        raise ApiProblem(415, "unsupported-media-type", "Unsupported Media Type",
                         f"send the protocol as {YAML_MEDIA_TYPES[0]} or as application/json {{\"yaml\": ...}}, "
                         f"not '{media or 'no content type'}'")
    if "\x00" in text:
        raise ApiProblem(422, "validation", "Invalid request", "the protocol text holds a NUL character",
                         errors=[FieldProblem(field="body", message="NUL characters are not allowed")])
    return text


def protocol_problem(error: ProtocolError) -> ApiProblem:
    """A 422 problem listing each (line, field, message) of a ProtocolError (413 for one too large)."""
    errors = [FieldProblem(field=field or "body", message=message, line=line) for line, field, message in error.problems]
    if isinstance(error, ProtocolTooLarge):
        return ApiProblem(413, "content-too-large", "Content Too Large", errors[0].message, errors=errors)
    count = len(errors)
    return ApiProblem(422, "protocol-invalid", "Invalid protocol",
                      f"the protocol has {count} problem{'s' if count != 1 else ''}: "
                      + "; ".join(f"{e.field}: {e.message}" for e in errors), errors=errors)


def not_found(error: KeyError) -> ApiProblem:
    return ApiProblem(404, "not-found", "Not Found", str(error.args[0]))


def summary(record: RevisionRecord, protocol: Protocol | None) -> ProtocolSummary:
    return ProtocolSummary(name=record.name, revision=record.revision, sha256=record.sha256,
                           description=protocol and protocol.description, rig=protocol and protocol.rig,
                           duration_s=protocol and protocol.duration_s, created_utc=record.created_utc,
                           author=record.author, source=record.source, archived_utc=record.archived_utc)


def revision_out(record: RevisionRecord, protocol: Protocol | None) -> ProtocolRevision:
    return ProtocolRevision(**summary(record, protocol).model_dump(), yaml=record.text,
                            protocol=protocol and protocol.model_dump(mode="json"))


def _location(record: RevisionRecord) -> str:
    return f"/api/v1/protocols/{record.name}?revision={record.revision}"


@router.get("/protocols", summary="List protocols (latest revision each)", responses=responses(401))
async def list_protocols(request: Request, _: Viewer,
                         include_archived: bool = Query(False, description="also list archived protocols")
                         ) -> list[ProtocolSummary]:
    library = request.app.state.context.library
    rows = await off_loop(request, library.latest, include_archived=include_archived)
    return [summary(record, protocol) for record, protocol in rows]


@router.get("/schemas/protocol", summary="JSON Schema of a protocol document (for generated forms)",
            responses=responses(401))
async def protocol_schema(_: Viewer) -> dict:
    return Protocol.model_json_schema()


@router.get("/protocols/{name}", summary="Get a protocol revision (latest unless ?revision=N)",
            responses=responses(401, 422, s404="No such protocol or revision"))
async def get_protocol(request: Request, name: str, _: Viewer,
                       revision: int | None = Query(None, ge=1, le=2**31 - 1, description="revision number")
                       ) -> ProtocolRevision:
    library = request.app.state.context.library
    try:
        record, protocol = await off_loop(request, library.get, name, revision)
    except KeyError as error:
        raise not_found(error) from None
    return revision_out(record, protocol)


@router.get("/protocols/{name}/revisions", summary="Every revision of a protocol, oldest first",
            responses=responses(401, s404="No such protocol"))
async def list_revisions(request: Request, name: str, _: Viewer) -> list[ProtocolSummary]:
    library = request.app.state.context.library
    rows = await off_loop(request, library.revisions, name)
    if not rows:
        raise ApiProblem(404, "not-found", "Not Found", f"no protocol '{name}'")
    return [summary(record, protocol) for record, protocol in rows]


@router.post("/protocols", status_code=201, summary="Create a protocol (revision 1)", openapi_extra=YAML_BODY,
             responses=responses(401, 403, 413, 422, s409="A protocol of that name exists", s415="Not YAML or JSON"))
async def create_protocol(request: Request, response: Response, principal: Admin) -> ProtocolRevision:
    text = await protocol_text(request)
    library = request.app.state.context.library
    try:
        record, protocol = await off_loop(request, library.create, text, author=principal.author)
    except ProtocolError as error:
        raise protocol_problem(error) from None
    except Conflict as error:
        raise ApiProblem(409, "conflict", "Conflict", str(error)) from None
    response.headers["Location"] = _location(record)
    return revision_out(record, protocol)


@router.put("/protocols/{name}", summary="Revise a protocol (201 new revision; 200 if the text is unchanged)",
            openapi_extra=YAML_BODY, status_code=201,
            responses=responses(401, 403, 413, 422, s404="No such protocol", s409="The protocol is archived",
                                s415="Not YAML or JSON"))
async def revise_protocol(request: Request, response: Response, name: str, principal: Admin) -> ProtocolRevision:
    text = await protocol_text(request)
    library = request.app.state.context.library
    try:
        record, protocol, added = await off_loop(request, library.revise, name, text, author=principal.author)
    except ProtocolError as error:
        raise protocol_problem(error) from None
    except KeyError as error:
        raise not_found(error) from None
    except Conflict as error:
        raise ApiProblem(409, "conflict", "Conflict", str(error)) from None
    response.status_code = 201 if added else 200
    response.headers["Location"] = _location(record)
    return revision_out(record, protocol)


@router.post("/protocols/validate", summary="Validate a protocol without saving it", openapi_extra=YAML_BODY,
             responses=responses(401, 403, 413, 422, s415="Not YAML or JSON"))
async def validate_protocol(request: Request, _: Operator) -> ValidationResult:
    text = await protocol_text(request)
    try:
        protocol = await off_loop(request, validate, text)
    except ProtocolError as error:
        raise protocol_problem(error) from None
    return ValidationResult(name=protocol.name, rig=protocol.rig, duration_s=protocol.duration_s,
                            segments=[s.name for s in protocol.segments],
                            sha256=hashlib.sha256(text.encode()).hexdigest())


@router.post("/protocols/{name}/archive", summary="Archive a protocol (hidden from the list, revisions kept)",
             responses=responses(401, 403, s404="No such protocol"))
async def archive_protocol(request: Request, name: str, _: Admin) -> ProtocolSummary:
    library = request.app.state.context.library
    try:
        record, protocol = await off_loop(request, library.archive, name)
    except KeyError as error:
        raise not_found(error) from None
    return summary(record, protocol)
