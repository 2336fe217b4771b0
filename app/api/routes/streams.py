"""Live streams: WebSocket `/stream` of decimated telemetry, SSE `/events` of run events, alarms and faults.

WebSocket `/stream?signals=…&rate_hz=…&sample_hz=…` (viewer; token in the handshake's header or
subprotocol, never the URL; Host and Origin this server's, app/api/auth.py).
JSON text messages, each with `type`:

- `start` when a run's telemetry starts: `run_id` and `document`, the run's start document
  (app/engine/execution/documents.py: protocol, design, controller, ..., the ring's schema [[column, SI unit], ...]);
- `meta` right after it: `run_id`, `units` {column: clinical unit} of the streamed columns, `sample_hz`;
- `data` every 1/rate_hz s while a run is active: `run_id`, `seq` (telemetry sequence number of the
  first engine step the message covers), `next_seq` (of the next message: equal to the next
  message's `seq`, so a client sees a gap), `missed` (steps overwritten before they could be sent),
  `t_s` [...] and `signals` {column: [...]} in clinical units (app/store/clinical.py); the rows are
  every k-th engine step (k = engine rate / sample_hz, counted on the sequence number, so the time
  base stays uniform across messages); NaN (a sensor dropout) is null;
- `idle` once a second between runs;
- `error` (then close 1008) for a bad query: `field` and `message`.

SSE `/events` (viewer; the bearer header, never `?token=`; Host and Origin as the WebSocket's): one event per
run document of the run manager's feed (app/runtime/feed.py, app/engine/execution/documents.py): `event:` its
kind (start, state, parameter, rejected, fault, engine_error, warning, alarm, estop, acknowledged, report,
metrics, recording, stop), `id:` its sequence number, `data:` the document's JSON with `seq`. The first event,
`status`, is the current run's status; while a run is active its `start` document follows at once (without an
id: it was published before this stream began), so a late listener learns the run before its events.
"""

import asyncio
import math
from typing import Annotated

import numpy as np
from fastapi import APIRouter, Depends, Request, WebSocket, WebSocketDisconnect
from fastapi.sse import EventSourceResponse, ServerSentEvent

from app.api.auth import REVALIDATE_S, WS_SUBPROTOCOL, Principal, require_role
from app.api.problems import ApiProblem, responses
from app.api.run_models import finite
from app.engine.limits import ENGINE_STEP_S, Range
from app.store.clinical import clinical_column

router = APIRouter(tags=["streams"])

WsViewer = Annotated[Principal, Depends(require_role("viewer"))]
"""A viewer (or higher) authenticated in the WebSocket handshake."""
SseViewer = Annotated[Principal, Depends(require_role("viewer", stream=True))]
"""A viewer (or higher) with the bearer header, on a Host and from an Origin of this server (app/api/auth.py)."""

DEFAULT_SIGNALS = ("sensor_p_lv_Pa", "sensor_p_ao_Pa", "sensor_h_ao_m", "sensor_q_pump_m3_s", "hr_bpm")
"""Telemetry columns streamed when the client names none."""
RATE_HZ = Range(1.0, 50.0)
"""Messages per second a client may ask for."""
SAMPLE_HZ = Range(1.0, 1.0 / ENGINE_STEP_S)
"""Samples per second per signal a client may ask for (up to every engine step)."""
IDLE_PERIOD_S = 1.0
"""Between runs, one idle message per this many seconds."""
SSE_POLL_S = 0.1
"""How often the SSE stream looks for new events, s."""


def run_manager(request: Request):
    """Dependency: the server's run manager; 503 without an engine."""
    manager = request.app.state.context.run_manager
    if manager is None:
        raise ApiProblem(503, "no-engine", "Service Unavailable", "this server runs without an engine")
    return manager


def _values(column, rows: np.ndarray, index: int) -> list:
    return [v if math.isfinite(v) else None for v in column.values(rows[:, index]).tolist()]


async def _send_error(websocket: WebSocket, field: str, message: str) -> None:
    await websocket.send_json({"type": "error", "field": field, "message": message})
    await websocket.close(code=1008, reason=f"{field}: {message}"[:120])


async def _watch_disconnect(websocket: WebSocket, gone: asyncio.Event) -> None:
    """Read (and ignore) client messages until the client goes."""
    try:
        while (await websocket.receive())["type"] != "websocket.disconnect":
            pass
    except (WebSocketDisconnect, RuntimeError):
        pass
    gone.set()


@router.websocket("/stream")
async def stream(websocket: WebSocket, principal: WsViewer, signals: str | None = None, rate_hz: float = 10.0,
                 sample_hz: float = 200.0):
    """Decimated live telemetry of the active run (module docstring)."""
    offered = websocket.scope.get("subprotocols", ())
    await websocket.accept(subprotocol=WS_SUBPROTOCOL if WS_SUBPROTOCOL in offered else None)
    manager = websocket.app.state.context.run_manager
    if manager is None:
        await _send_error(websocket, "engine", "this server runs without an engine")
        return
    if not (math.isfinite(rate_hz) and RATE_HZ.contains(rate_hz)):
        await _send_error(websocket, "query.rate_hz", f"{rate_hz:g} Hz is outside the allowed range "
                                                      f"{RATE_HZ.low:g}-{RATE_HZ.high:g} Hz")
        return
    if not (math.isfinite(sample_hz) and SAMPLE_HZ.contains(sample_hz)):
        await _send_error(websocket, "query.sample_hz", f"{sample_hz:g} Hz is outside the allowed range "
                                                        f"{SAMPLE_HZ.low:g}-{SAMPLE_HZ.high:g} Hz")
        return
    wanted = [s.strip() for s in signals.split(",") if s.strip()] if signals else list(DEFAULT_SIGNALS)
    stride = max(1, round(1.0 / (ENGINE_STEP_S * sample_hz)))
    gone = asyncio.Event()
    watcher = asyncio.create_task(_watch_disconnect(websocket, gone))
    run_id, seq, columns, next_idle = None, None, None, 0.0
    loop = asyncio.get_running_loop()
    api, next_check = websocket.app.state.context.api, loop.time() + REVALIDATE_S
    try:
        while not gone.is_set():
            if loop.time() >= next_check:
                if not api.token_active(principal.token_id):
                    await _send_error(websocket, "token", "the token was revoked")
                    return
                next_check = loop.time() + REVALIDATE_S
            reader = manager.reader()
            view = reader.telemetry_since(seq if reader.run_id == run_id else None)
            if view is not None and view.run_id != run_id:  # a new run: its start document, its columns, from now
                run_id, recorded = view.run_id, dict(view.signals)
                by_name = {clinical_column(s, u).name: s for s, u in recorded.items()}
                names = [by_name.get(s, s) for s in wanted]
                unknown = [s for s in names if s not in recorded]
                if unknown:
                    await _send_error(websocket, "query.signals", f"{', '.join(unknown)} not in the telemetry "
                                      f"(allowed: {', '.join(recorded)})")
                    return
                columns = [(clinical_column(s, recorded[s]), [n for n, _ in view.signals].index(s)) for s in names]
                time_index = [n for n, _ in view.signals].index("t_s")
                seq = view.next_seq
                await websocket.send_json({"type": "start", "run_id": run_id, "document": reader.start.to_json()})
                await websocket.send_json({"type": "meta", "run_id": run_id, "sample_hz": 1.0 / (ENGINE_STEP_S * stride),
                                           "units": {c.name: c.unit for c, _ in columns}})
            elif view is not None:
                rows, next_seq, missed = view.rows, view.next_seq, view.missed
                first = next_seq - len(rows)
                keep = rows[(-first) % stride::stride]
                await websocket.send_json({
                    "type": "data", "run_id": run_id, "seq": seq, "next_seq": next_seq, "missed": missed,
                    "t_s": keep[:, time_index].tolist(),
                    "signals": {c.name: _values(c, keep, i) for c, i in columns}})
                seq = next_seq
            else:
                run_id, seq = None, None
                if loop.time() >= next_idle:
                    await websocket.send_json({"type": "idle", "status": finite(reader.status())})
                    next_idle = loop.time() + IDLE_PERIOD_S
            try:
                await asyncio.wait_for(gone.wait(), 1.0 / rate_hz)
            except asyncio.TimeoutError:
                pass
    except (WebSocketDisconnect, RuntimeError, OSError):
        pass
    finally:
        watcher.cancel()


# FastAPI documents each event of an EventSourceResponse (`itemSchema`); a `schema` next to it would describe the
# whole stream (OpenAPI 3.2), so the 200 answer gives only an example.
@router.get("/events", response_class=EventSourceResponse,
            summary="Server-sent events: run state changes, parameter changes, alarms, faults (text/event-stream)",
            responses={**responses(401, s403="An Origin that is not this server",
                                   s421="A Host this server does not answer streams to (HMCL_ALLOWED_HOSTS)",
                                   s503="No engine"), 200: {
                "description": "An endless text/event-stream, one event per run event",
                "content": {"text/event-stream": {
                    "example": 'event: state\nid: 7\ndata: {"kind": "state", "run_id": "20261213T151504Z-3fa2c1", '
                               '"old": "running", "new": "faulted", "message": "E-stop", "seq": 7}\n\n'}}}})
async def events(request: Request, principal: SseViewer, manager=Depends(run_manager)):
    subscription = manager.subscribe()
    api, loop = request.app.state.context.api, asyncio.get_running_loop()
    next_check = loop.time() + REVALIDATE_S
    try:
        reader = manager.reader()
        yield ServerSentEvent(data={"kind": "status", **finite(reader.status())}, event="status")
        if reader.active:
            yield ServerSentEvent(data=finite(reader.start.to_json()), event="start")
        while True:
            for event in subscription.drain():
                yield ServerSentEvent(data=finite(event), event=event["kind"], id=str(event["seq"]))
            if loop.time() >= next_check:
                if not api.token_active(principal.token_id):  # revoked: the stream ends
                    return
                next_check = loop.time() + REVALIDATE_S
            await asyncio.sleep(SSE_POLL_S)
    finally:
        manager.unsubscribe(subscription)
