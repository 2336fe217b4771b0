"""Studies: start one (a study file's YAML; operator), follow it, read its rows, cancel it (app/runtime/studies.py).

The body is a study document as a protocol's is (`text/yaml`, or JSON `{"yaml": ...}`); a closed-loop study names a
shipped protocol. Validation runs in the protocol-parsing thread, off the event loop; the study itself in a
process of its own at the lowest CPU priority, here or on a Dask scheduler the server allows (`?scheduler=`).
Rows: `GET /studies/{id}/members` a JSON page at a time (limit, offset, sort, order), or the whole table as CSV
or the Parquet file; progress: `GET /studies/{id}/events` (SSE).
"""

import asyncio
import io
import math
from typing import Literal

import pyarrow.csv as pa_csv
from fastapi import APIRouter, Depends, Query, Request, Response
from fastapi.responses import FileResponse
from fastapi.sse import EventSourceResponse, ServerSentEvent
from pydantic import BaseModel

from app.api.auth import REVALIDATE_S, Operator, Viewer
from app.api.models import FieldProblem
from app.api.problems import ApiProblem, responses
from app.api.run_models import finite
from app.api.routes.protocols import YAML_BODY, not_found, off_loop, protocol_problem, protocol_text
from app.engine.protocols.protocol import ProtocolError
from app.runtime.studies import StudyBusy
from app.studies.progress import Progress
from app.studies.rows import BadSort, RowsNotReadable, check_readable, read_page, whole_table
from app.studies.schedulers import SchedulerError
from app.studies.study import SHIPPED_STUDIES, member_count, parse_study

router = APIRouter(tags=["studies"])

STUDY_POLL_S = 0.25
"""How often a study's event stream looks at its progress, s."""
END_EVENTS = {"done": "finished", "failed": "failed", "cancelled": "cancelled"}
"""The last event of a study's stream, by the state it ended in."""


class StudyOut(BaseModel):
    """A study and where it stands."""

    id: str
    name: str
    kind: str
    design: Literal["grid", "random", "sobol", "morris"]
    parameters: list[str]
    """The parameters the study varies, in the file's order."""
    state: Literal["running", "done", "cancelled", "failed"]
    members: int
    completed: int
    """Members finished so far."""
    progress: Progress | None
    """While it runs (app/studies/progress.py)."""
    scheduler: str
    """'local', or the Dask scheduler it runs on."""
    started_utc: str
    summary: dict | None
    """The runner's summary (min / median / max of every output, timing; a sensitivity design's `indices`), once
    the study ended."""
    error: str | None
    """Why a failed study failed, when known."""


def _json(study: dict) -> dict:
    """The study as JSON (StudyOut; no NaN)."""
    return finite(StudyOut(**study).model_dump())


def _jobs(request: Request):
    return request.app.state.context.studies


@router.post("/studies", status_code=202, summary="Start a study (one at a time; 202 + Location)",
             openapi_extra=YAML_BODY,
             responses=responses(401, 403, 413, 422, s409="A study is running", s415="Not YAML or JSON"))
async def start_study(request: Request, response: Response, _: Operator,
                      scheduler: str | None = Query(None, description="a Dask scheduler tcp://HOST:PORT the server "
                                                    "allows (hmcl serve --allow-scheduler); default: this machine")
                      ) -> StudyOut:
    text = await protocol_text(request)
    try:
        study = await off_loop(request, _jobs(request).start, text, scheduler)
    except ProtocolError as error:
        raise protocol_problem(error) from None
    except SchedulerError as error:
        raise ApiProblem(422, "validation", "Invalid request", f"query.scheduler: {error}",
                         errors=[FieldProblem(field="query.scheduler", message=str(error))]) from None
    except StudyBusy as error:
        raise ApiProblem(409, "conflict", "Conflict", str(error)) from None
    response.headers["Location"] = f"{request.url.path}/{study['id']}"
    return StudyOut(**study)


@router.get("/studies", summary="Every study, newest first", responses=responses(401))
async def list_studies(request: Request, _: Viewer) -> list[StudyOut]:
    return [StudyOut(**s) for s in await off_loop(request, _jobs(request).list)]


class StudyExample(BaseModel):
    """A study file shipped with hmcl (studies/)."""

    file: str
    name: str
    kind: str
    design: str
    members: int
    description: str
    yaml: str


def shipped_examples() -> list[dict]:
    """The shipped study files, by file name."""
    examples = []
    for path in sorted(SHIPPED_STUDIES.glob("*.yaml")):
        text = path.read_text()
        study, _ = parse_study(text, path.name)
        examples.append({"file": path.name, "name": study.name, "kind": study.kind, "design": study.design.kind,
                         "members": member_count(study), "description": study.description.strip(), "yaml": text})
    return examples


@router.get("/studies/examples", summary="The study files shipped with hmcl (studies/), to start or adapt",
            responses=responses(401))
async def study_examples(request: Request, _: Viewer) -> list[StudyExample]:
    return [StudyExample(**e) for e in await off_loop(request, shipped_examples)]


@router.get("/studies/{study_id}", summary="A study and its progress", responses=responses(401, s404="No such study"))
async def get_study(request: Request, study_id: str, _: Viewer) -> StudyOut:
    try:
        return StudyOut(**await off_loop(request, _jobs(request).get, study_id))
    except KeyError as error:
        raise not_found(error) from None


MAX_PAGE_ROWS = 1000
"""Most rows a JSON page of a study's members holds."""
DEFAULT_PAGE_ROWS = 100
"""Rows of a JSON page when the request names no limit."""


class MembersPage(BaseModel):
    """A page of a study's rows (app/studies/rows.py): a row per member, its parameters and outputs (null for NaN)."""

    total: int
    """Rows in the study's table (members finished)."""
    offset: int
    limit: int
    sort: str | None
    """The column the rows are sorted by (stable; missing values last), or None: member order."""
    order: Literal["asc", "desc"]
    columns: list[str]
    """The table's columns, in its order."""
    rows: list[dict]


def _page_problem(field: str, message: str) -> ApiProblem:
    return ApiProblem(422, "validation", "Invalid request", f"query.{field}: {message}",
                      errors=[FieldProblem(field=f"query.{field}", message=message)])


@router.get("/studies/{study_id}/members", summary="A study's rows (a member each): a JSON page, or CSV or Parquet",
            responses={**responses(401, 422, s404="No such study, or no row readable yet (it runs)"),
                       200: {"model": MembersPage, "description": "format=json: a page of rows; csv: text/csv; "
                             "parquet: the file"}})
async def study_members(request: Request, study_id: str, _: Viewer,
                        format: Literal["json", "csv", "parquet"] = Query("json", description="json: a page of "
                                                                         "rows; csv, parquet: the whole table"),
                        limit: int | None = Query(None, ge=1, le=MAX_PAGE_ROWS, description=f"rows of the JSON "
                                                  f"page (default {DEFAULT_PAGE_ROWS})"),
                        offset: int | None = Query(None, ge=0, description="first row of the JSON page (default 0)"),
                        sort: str | None = Query(None, description="a column to sort the JSON page by "
                                                 "(default: member order)"),
                        order: Literal["asc", "desc"] | None = Query(None, description="the sort's direction "
                                                                     "(default asc)")):
    try:
        path = _jobs(request).members_file(study_id)
    except KeyError as error:
        raise not_found(error) from None
    if path is None:
        raise ApiProblem(404, "not-found", "Not Found", f"study '{study_id}' has no rows yet")
    if format != "json":
        paging = (("limit", limit), ("offset", offset), ("sort", sort), ("order", order))
        given = next((name for name, value in paging if value is not None), None)
        if given is not None:
            raise _page_problem(given, f"pages are JSON only (format=json); format={format} is the whole table")
    limit, offset, order = DEFAULT_PAGE_ROWS if limit is None else limit, offset or 0, order or "asc"
    try:
        if format == "parquet":
            await off_loop(request, check_readable, path)  # the study closed it: not a half-written file
            return FileResponse(path, media_type="application/vnd.apache.parquet", filename=f"{study_id}.parquet")
        if format == "csv":
            sink = io.BytesIO()
            pa_csv.write_csv(await off_loop(request, whole_table, path), sink)
            return Response(sink.getvalue(), media_type="text/csv",
                            headers={"Content-Disposition": f'attachment; filename="{study_id}.csv"'})
        page = await off_loop(request, read_page, path, offset, limit, sort, order)
    except RowsNotReadable as error:
        raise ApiProblem(404, "not-found", "Not Found", str(error)) from None
    except BadSort as error:
        raise _page_problem("sort", str(error)) from None
    if offset > page.total:
        raise _page_problem("offset", f"0 to {page.total} (the study has {page.total} rows)")
    rows = [{k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in row.items()}
            for row in page.rows.to_pylist()]  # JSON has no NaN
    return MembersPage(total=page.total, offset=offset, limit=limit, sort=sort, order=order, columns=page.columns,
                       rows=rows)


@router.delete("/studies/{study_id}", status_code=202, summary="Cancel a running study (its finished rows are kept)",
               responses=responses(401, 403, s404="No such study"))
async def cancel_study(request: Request, study_id: str, _: Operator) -> StudyOut:
    try:
        return StudyOut(**await off_loop(request, _jobs(request).cancel, study_id))
    except KeyError as error:
        raise not_found(error) from None


async def _existing_study(request: Request, study_id: str) -> dict:
    """Dependency: the study (404 before a stream starts if there is none)."""
    try:
        return await off_loop(request, _jobs(request).get, study_id)
    except KeyError as error:
        raise not_found(error) from None


@router.get("/studies/{study_id}/events", response_class=EventSourceResponse,
            summary="Server-sent events of a study: its progress, then finished, failed or cancelled",
            responses={**responses(401, s404="No such study"), 200: {
                "description": "A text/event-stream: `progress` events while the study runs (data: the study, with "
                               "`progress` {done, total, failed, members_per_s, eta_s, elapsed_s}), then one "
                               "`finished`, `failed` or `cancelled` (data: the study with its summary), then the end",
                "content": {"text/event-stream": {
                    "example": 'event: progress\nid: 3\ndata: {"id": "20261218T131500Z-3fa2c1", "state": "running", '
                               '"progress": {"done": 96, "total": 238, "failed": 0, "members_per_s": 41.2, '
                               '"eta_s": 3.4, "elapsed_s": 2.3}, ...}\n\n'}}}})
async def study_events(request: Request, study_id: str, principal: Viewer, study: dict = Depends(_existing_study)):
    """The bearer header authenticates, as on every other route (the dashboard reads the stream with fetch, so the
    token never goes in a URL); a revoked token ends the stream within REVALIDATE_S."""
    jobs, api = _jobs(request), request.app.state.context.api
    loop = asyncio.get_running_loop()
    next_check, seq, shown = loop.time() + REVALIDATE_S, 0, None
    while True:
        if study["state"] != "running":
            yield ServerSentEvent(data=_json(study), event=END_EVENTS[study["state"]], id=str(seq))
            return
        if study["progress"] != shown:
            shown = study["progress"]
            yield ServerSentEvent(data=_json(study), event="progress", id=str(seq))
            seq += 1
        if loop.time() >= next_check:
            if not api.token_active(principal.token_id):
                return
            next_check = loop.time() + REVALIDATE_S
        await asyncio.sleep(STUDY_POLL_S)
        study = await off_loop(request, jobs.get, study_id)
