"""Studies: start one (a study file's YAML; operator), follow it, read its rows, cancel it (app/runtime/studies.py).

The body is a study document as a protocol's is (`text/yaml`, or JSON `{"yaml": ...}`); a closed-loop study names a
shipped protocol. Validation runs in the protocol-parsing thread, off the event loop; the study itself in a
process of its own at the lowest CPU priority. Rows: `GET /studies/{id}/members` as JSON, CSV or the Parquet file.
"""

import io
import math
from typing import Literal

import pyarrow.csv as pa_csv
import pyarrow.parquet as pq
from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import FileResponse
from pydantic import BaseModel

from app.api.auth import Operator, Viewer
from app.api.problems import ApiProblem, responses
from app.api.routes.protocols import YAML_BODY, not_found, off_loop, protocol_problem, protocol_text
from app.engine.protocols.protocol import ProtocolError
from app.runtime.studies import StudyBusy

router = APIRouter(tags=["studies"])


class StudyOut(BaseModel):
    """A study and where it stands."""

    id: str
    name: str
    kind: str
    state: Literal["running", "done", "cancelled", "failed"]
    members: int
    completed: int
    """Members finished so far."""
    started_utc: str
    summary: dict | None
    """The runner's summary (min / median / max of every output, timing), once the study ended."""


def _jobs(request: Request):
    return request.app.state.context.studies


@router.post("/studies", status_code=202, summary="Start a study (one at a time; 202 + Location)",
             openapi_extra=YAML_BODY,
             responses=responses(401, 403, 413, 422, s409="A study is running", s415="Not YAML or JSON"))
async def start_study(request: Request, response: Response, _: Operator) -> StudyOut:
    text = await protocol_text(request)
    try:
        study = await off_loop(request, _jobs(request).start, text)
    except ProtocolError as error:
        raise protocol_problem(error) from None
    except StudyBusy as error:
        raise ApiProblem(409, "conflict", "Conflict", str(error)) from None
    response.headers["Location"] = f"{request.url.path}/{study['id']}"
    return StudyOut(**study)


@router.get("/studies", summary="Every study, newest first", responses=responses(401))
async def list_studies(request: Request, _: Viewer) -> list[StudyOut]:
    return [StudyOut(**s) for s in await off_loop(request, _jobs(request).list)]


@router.get("/studies/{study_id}", summary="A study and its progress", responses=responses(401, s404="No such study"))
async def get_study(request: Request, study_id: str, _: Viewer) -> StudyOut:
    try:
        return StudyOut(**await off_loop(request, _jobs(request).get, study_id))
    except KeyError as error:
        raise not_found(error) from None


@router.get("/studies/{study_id}/members", summary="A study's rows (a member each) as JSON, CSV or Parquet",
            responses=responses(401, 422, s404="No such study, or no row written yet"))
async def study_members(request: Request, study_id: str, _: Viewer,
                        format: Literal["json", "csv", "parquet"] = Query("json")):
    try:
        path = _jobs(request).members_file(study_id)
    except KeyError as error:
        raise not_found(error) from None
    if path is None:
        raise ApiProblem(404, "not-found", "Not Found", f"study '{study_id}' has no rows yet")
    if format == "parquet":
        return FileResponse(path, media_type="application/vnd.apache.parquet", filename=f"{study_id}.parquet")
    table = await off_loop(request, pq.read_table, path)
    if format == "json":
        return [{k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in row.items()}
                for row in table.to_pylist()]  # JSON has no NaN
    sink = io.BytesIO()
    pa_csv.write_csv(table, sink)
    return Response(sink.getvalue(), media_type="text/csv",
                    headers={"Content-Disposition": f'attachment; filename="{study_id}.csv"'})


@router.delete("/studies/{study_id}", status_code=202, summary="Cancel a running study (its finished rows are kept)",
               responses=responses(401, 403, s404="No such study"))
async def cancel_study(request: Request, study_id: str, _: Operator) -> StudyOut:
    try:
        return StudyOut(**await off_loop(request, _jobs(request).cancel, study_id))
    except KeyError as error:
        raise not_found(error) from None
