"""Errors as RFC 9457 problem details, and the request-body guard.

Every error the API returns is `application/problem+json`: type, title, status, detail, instance,
and for invalid input an `errors` list naming each field with what is wrong and, where there is one,
the allowed range in words. Bad input is always a 4xx; a 500 means a bug and says nothing more.

`BodyGuard` (pure ASGI middleware) reads a request body before any route sees it: more than
`max_bytes` (by Content-Length or as it streams) is 413; a JSON body that does not parse, or holds
NaN, Infinity or a number too large for a float (1e999), is 422 naming the field. The route then
reads the buffered body as usual.
"""

import json
import logging
import math
import sqlite3
from http import HTTPStatus

from fastapi import Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.api.models import FieldProblem, Problem

PROBLEM_MEDIA_TYPE = "application/problem+json"
PROBLEM_TYPE_PREFIX = "urn:hmcl:problem:"

MAX_BODY_BYTES = 1 << 20
"""Largest request body, bytes (1 MiB: a protocol YAML is a few kB)."""

_log = logging.getLogger("hmcl.api")


class ApiProblem(Exception):
    """Raise in a route to answer with a problem: status, a short slug for the type URI, title, detail."""

    def __init__(self, status: int, slug: str, title: str, detail: str = "", *,
                 errors: list[FieldProblem] | None = None, headers: dict | None = None) -> None:
        super().__init__(detail or title)
        self.status, self.slug, self.title, self.detail = status, slug, title, detail
        self.errors, self.headers = errors, headers


def problem_response(status: int, title: str, detail: str = "", *, instance: str = "", slug: str | None = None,
                     errors: list[FieldProblem] | None = None, headers: dict | None = None) -> JSONResponse:
    """A problem+json response (type about:blank unless a slug names a specific problem)."""
    body = Problem(type=PROBLEM_TYPE_PREFIX + slug if slug else "about:blank", title=title, status=status,
                   detail=detail, instance=instance, errors=errors)
    return JSONResponse(body.model_dump(exclude_none=True), status_code=status, media_type=PROBLEM_MEDIA_TYPE,
                        headers=headers)


def _dotted(loc) -> str:
    """("body", "segments", 0, "hr_bpm") -> body.segments[0].hr_bpm."""
    text = ""
    for part in loc:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text


def _validation_message(error: dict) -> str:
    if error["type"] == "extra_forbidden":
        return "unknown field"
    if error["type"] == "missing":
        return "required field is missing"
    return error["msg"].removeprefix("Value error, ")


async def _api_problem(request: Request, exc: ApiProblem) -> JSONResponse:
    return problem_response(exc.status, exc.title, exc.detail, instance=request.url.path, slug=exc.slug,
                            errors=exc.errors, headers=exc.headers)


async def _http_exception(request: Request, exc: StarletteHTTPException) -> JSONResponse:
    title = HTTPStatus(exc.status_code).phrase
    detail = exc.detail if isinstance(exc.detail, str) and exc.detail != title else ""
    return problem_response(exc.status_code, title, detail, instance=request.url.path,
                            headers=getattr(exc, "headers", None))


async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    errors = [FieldProblem(field=_dotted(e["loc"]), message=_validation_message(e)) for e in exc.errors()]
    fields = ", ".join(e.field for e in errors)
    return problem_response(422, "Invalid request", f"invalid: {fields}", instance=request.url.path,
                            slug="validation", errors=errors)


async def _store_refused(request: Request, exc: sqlite3.OperationalError) -> JSONResponse:
    """The database refused a write (disk full, I/O error): 507 with its cause, nothing changed."""
    _log.error("database error answering %s %s: %s", request.method, request.url.path, exc)
    return problem_response(507, "Insufficient Storage", f"the database refused the change ({exc}); "
                            "nothing was changed", instance=request.url.path, slug="storage")


async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
    _log.exception("unexpected error answering %s %s", request.method, request.url.path)
    return problem_response(500, "Internal Server Error", "an unexpected error; the server log has the details",
                            instance=request.url.path)


def install_problem_handlers(app) -> None:
    """Answer every error of `app` with problem+json."""
    app.add_exception_handler(ApiProblem, _api_problem)
    app.add_exception_handler(StarletteHTTPException, _http_exception)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(sqlite3.OperationalError, _store_refused)
    app.add_exception_handler(Exception, _unexpected)


PROBLEM_RESPONSES = {
    status: {"model": Problem, "description": description}
    for status, description in ((401, "No valid bearer token"), (403, "The token's role is too low"),
                                (413, "Body larger than 1 MiB"), (422, "Invalid input, each field named"))
}
"""OpenAPI `responses` entries shared by the routes."""


def responses(*statuses: int, **descriptions: str) -> dict:
    """OpenAPI responses: the shared problem statuses, plus route-specific ones given as `s404="No such ..."`."""
    out = {s: PROBLEM_RESPONSES[s] for s in statuses}
    for key, description in descriptions.items():
        out[int(key.removeprefix("s"))] = {"model": Problem, "description": description}
    return out


class _NonFinite:
    """Marker for a JSON number that is not a finite float (NaN, Infinity, 1e999)."""

    def __init__(self, text: str) -> None:
        self.text = text


def _float_or_marker(text: str):
    value = float(text)
    return value if math.isfinite(value) else _NonFinite(text)


def _non_finite_paths(value, loc=("body",)) -> list[tuple]:
    """Locations of the non-finite markers in a parsed JSON value."""
    if isinstance(value, _NonFinite):
        return [loc]
    if isinstance(value, dict):
        return [p for key, item in value.items() for p in _non_finite_paths(item, (*loc, key))]
    if isinstance(value, list):
        return [p for i, item in enumerate(value) for p in _non_finite_paths(item, (*loc, i))]
    return []


def _is_json(content_type: str) -> bool:
    media = content_type.split(";")[0].strip().lower()
    return media == "application/json" or media.endswith("+json")


class BodyGuard:
    """ASGI middleware: 413 for bodies over max_bytes, 422 for JSON that is invalid or not finite."""

    def __init__(self, app, max_bytes: int = MAX_BODY_BYTES) -> None:
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope["method"] in ("GET", "HEAD", "OPTIONS"):
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]}
        length = headers.get("content-length", "")
        if length.isdigit() and int(length) > self.max_bytes:
            await self._too_large(scope, receive, send)
            return
        chunks, size, more = [], 0, True
        while more:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_bytes:
                await self._too_large(scope, receive, send)
                return
            chunks.append(chunk)
            more = message.get("more_body", False)
        body = b"".join(chunks)
        if body and _is_json(headers.get("content-type", "")):
            problem = self._json_problem(body, scope["path"])
            if problem is not None:
                await problem(scope, receive, send)
                return
        replayed = False

        async def replay():
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)

    async def _too_large(self, scope, receive, send) -> None:
        response = problem_response(413, "Content Too Large", f"the request body is larger than {self.max_bytes} "
                                    f"bytes (allowed: up to {self.max_bytes} bytes)", instance=scope["path"],
                                    slug="body-too-large", errors=[FieldProblem(
                                        field="body", message=f"larger than the allowed {self.max_bytes} bytes")])
        await response(scope, receive, send)

    @staticmethod
    def _json_problem(body: bytes, path: str) -> JSONResponse | None:
        """A 422 response for invalid or non-finite JSON, else None."""
        try:
            value = json.loads(body, parse_float=_float_or_marker, parse_constant=_NonFinite)
        except json.JSONDecodeError as error:
            message = f"invalid JSON: {error.msg} at line {error.lineno} column {error.colno}"
            return problem_response(422, "Invalid request", message, instance=path, slug="validation",
                                    errors=[FieldProblem(field="body", message=message)])
        except (ValueError, RecursionError) as error:  # undecodable bytes, integers beyond 4300 digits, nesting
            message = f"invalid JSON: {str(error).splitlines()[0]}"
            return problem_response(422, "Invalid request", message, instance=path, slug="validation",
                                    errors=[FieldProblem(field="body", message=message)])
        paths = _non_finite_paths(value)
        if not paths:
            return None
        errors = [FieldProblem(field=_dotted(loc), message="must be a finite number (NaN and ±infinity are not "
                                                             "allowed; floats range up to about ±1.8e308)")
                  for loc in paths]
        return problem_response(422, "Invalid request", f"not finite: {', '.join(e.field for e in errors)}",
                                instance=path, slug="validation", errors=errors)
