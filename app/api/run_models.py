"""Request and response bodies of the run, live-change and stream endpoints (pydantic, with OpenAPI examples).

Values that came from the engine or a recording may hold NaN or ±inf (a sensor dropout, a timing
figure before the first sample); `finite()` turns them into null so that every answer is valid JSON.
"""

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from app.api.models import ApiModel, ControllerKind, Design
from app.engine.execution.documents import EventKind
from app.engine.limits import CONDITION_RAMP_S, LIVE_PARAMETERS

RUN_STATES = ("idle", "running", "stopping", "stopped", "aborted", "faulted")
RunStateName = Literal[RUN_STATES]
Condition = Literal["partial", "full"]
EventKindName = Literal[tuple(kind.value for kind in EventKind)]


def finite(value):
    """value with every non-finite float (recursively in dicts, lists and tuples) replaced by None."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: finite(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite(item) for item in value]
    return value


class RunCreate(ApiModel):
    """A run of a stored protocol revision, with optional overrides of its design, controller and seed."""

    model_config = ConfigDict(json_schema_extra={"examples": [
        {"protocol": "partial-91", "revision": 1, "notes": "bench check"},
        {"protocol": "full-60", "design": "sota", "controller": "siso", "seed": 7, "paced": False}]})

    protocol: str = Field(min_length=1, max_length=64)
    """Name of a stored protocol."""
    revision: int | None = Field(default=None, ge=1, le=2**31 - 1)
    """Its revision (default: the latest)."""
    design: Design | None = None
    """Rig design instead of the protocol's."""
    controller: ControllerKind | None = None
    """Controller instead of the protocol's."""
    seed: int | None = Field(default=None, ge=0, le=2**32 - 1)
    """Seed of the simulated rig's realism instead of the protocol's."""
    driver: str | None = Field(default=None, max_length=200, examples=["sim", "udp://192.168.1.20:5005"])
    """Rig driver instead of the server's: sim or udp://HOST:PORT."""
    notes: str = Field(default="", max_length=2000)
    paced: bool = True
    """False runs the protocol as fast as it computes (simulated rig only): a batch run, like pre-flight."""


class RunAccepted(BaseModel):
    """A run that was created and whose engine is starting; poll `location` or watch /events."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "run_id": "20261213T151504Z-3fa2c1", "state": "idle", "location": "/api/v1/runs/20261213T151504Z-3fa2c1"}]})

    run_id: str
    state: RunStateName
    location: str


class RunSummary(BaseModel):
    """A run as stored: protocol revision, settings, who and when, how it ended."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "id": "20261213T151504Z-3fa2c1", "state": "stopped", "protocol_name": "partial-91", "protocol_revision": "1",
        "protocol_sha256": "5d41402abc4b2a76b9719d911017c592" * 2, "rig_design": "atraumatic", "driver": "sim",
        "software_version": "0.1.0", "operator": "token:2:bench", "created_utc": "2026-12-13T15:15:04.123+00:00",
        "started_utc": "2026-12-13T15:15:05.010+00:00", "ended_utc": "2026-12-13T15:15:25.020+00:00",
        "fault_cause": None, "settings": {"controller": "mimo", "seed": 0, "paced": True, "notes": ""}}]})

    id: str
    state: RunStateName
    protocol_name: str
    protocol_revision: str
    protocol_sha256: str
    rig_design: str
    driver: str
    software_version: str
    operator: str
    created_utc: str
    started_utc: str | None
    ended_utc: str | None
    fault_cause: str | None
    settings: dict


class SafetyState(BaseModel):
    """The safety supervisor's view: tripped now, warning bit field, and the latched fault (until acknowledged)."""

    tripped: bool | None
    warn_mask: int | None
    latched_fault: dict | None


class RunDetail(RunSummary):
    """One run; for the active run also where it is, its timing health and its latest per-beat metrics."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        **RunSummary.model_config["json_schema_extra"]["examples"][0], "state": "running", "ended_utc": None,
        "active": True, "elapsed_s": 7.25, "segment": "steady", "segment_index": 0,
        "timing": {"window_s": 1.0, "exec_mean_us": 41.0, "exec_max_us": 180.0, "late_max_us": 95.0,
                   "late_steps": 0},
        "safety": {"tripped": False, "warn_mask": 0, "latched_fault": None},
        "latest_beat": {"beat": 10, "start_s": 6.6, "metrics": {"q_pump": {"mean_L_min": 3.1}}}, "report": None}]})

    active: bool
    """True while this is the run the engine is executing."""
    elapsed_s: float | None
    """Run time of the newest telemetry row, s (active run only)."""
    segment: str | None
    segment_index: int | None
    timing: dict | None
    """Live timing health over the newest second of steps (active run); once ended, the engine's final timing
    report as logged (execution, lateness, missed deadlines)."""
    safety: SafetyState
    latest_beat: dict | None
    """Metrics of the last complete beat (clinical units), active run only."""
    report: dict | None
    """The engine's final report (steps, timing, trip, link), once the run has ended in this server."""
    start: dict | None = None
    """The run's start document (app/engine/execution/documents.py Start): protocol, revision, design, controller, realism,
    condition, segments, dt_s, seed and the telemetry schema [[column, unit], ...]."""


class RunCommand(RunSummary):
    """A stop or abort sent to the engine; its state event echoes command_id."""

    command_id: str
    """32 hex digits (uuid4), unique across server restarts."""


def _live_field(name: str):
    """A live parameter's field: optional, with its range, unit and (when ramped) rate from limits.LIVE_PARAMETERS in
    its JSON Schema."""
    spec = LIVE_PARAMETERS[name]
    extra = {"minimum": spec.allowed.low, "maximum": spec.allowed.high, "x-unit": spec.unit}
    if spec.rate_per_s is not None:
        extra["x-ramp-rate-per-s"] = spec.rate_per_s
    return Field(default=None, json_schema_extra=extra)


class RunPatch(ApiModel):
    """Live parameters of the active run (ranges and rates: limits.LIVE_PARAMETERS); each is validated here, then
    ramped by the engine."""

    model_config = ConfigDict(json_schema_extra={"examples": [{"hr_bpm": 120}, {"pump_speed_rpm": 4800},
                                                              {"contractility": 1.3, "systemic_resistance": 0.8},
                                                              {"condition": "full", "pressure_pole_rad_s": -90}]})

    hr_bpm: float | None = _live_field("hr_bpm")
    """Heart rate of the virtual patient, bpm (ramped)."""
    pump_speed_rpm: float | None = _live_field("pump_speed_rpm")
    """Blood-pump speed, rpm (ramped)."""
    contractility: float | None = _live_field("contractility")
    """Factor on the condition's ESPVR, − (ramped)."""
    systemic_resistance: float | None = _live_field("systemic_resistance")
    """Factor on the condition's systemic vascular resistance, − (ramped)."""
    blood_volume_change_mL: float | None = _live_field("blood_volume_change_mL")
    """Blood given (+) or withdrawn (−) relative to the condition, mL (closed circulation; ramped: an infusion)."""
    condition: Condition | None = Field(default=None, json_schema_extra={"x-ramp-s": CONDITION_RAMP_S})
    """Patient condition (every parameter ramped over CONDITION_RAMP_S)."""
    pressure_pole_rad_s: float | None = _live_field("pressure_pole_rad_s")
    """Closed-loop pole of the pressure reference behaviour, rad/s (applied at once)."""


class RunChanges(BaseModel):
    """Changes sent to the engine as one command; it answers each with a parameter event (or a rejected one) at a
    step boundary, echoing command_id."""

    model_config = ConfigDict(json_schema_extra={"examples": [{"run_id": "20261213T151504Z-3fa2c1",
                                                               "requested": {"hr_bpm": 120.0},
                                                               "command_id": "5f0c6e1d2b3a4c59a8e7d6c5b4a39281"}]})

    run_id: str
    requested: dict
    command_id: str
    """32 hex digits (uuid4), unique across server restarts."""


class EventOut(BaseModel):
    """One entry of a run's log: its columns and its typed document (app/engine/execution/documents.py)."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "id": 12, "t_s": 4.0005, "wall_utc": "2026-12-13T15:15:09.010+00:00", "kind": "parameter",
        "source": "token:2:bench", "old": 91.0, "new": 120.0, "message": "hr_bpm",
        "command_id": "5f0c6e1d2b3a4c59a8e7d6c5b4a39281",
        "document": {"kind": "parameter", "run_id": "20261213T151504Z-3fa2c1", "t_s": 4.0005,
                     "source": "token:2:bench", "name": "hr_bpm", "old": 91.0, "new": 120.0,
                     "command_id": "5f0c6e1d2b3a4c59a8e7d6c5b4a39281"}}]})

    id: int
    t_s: float | None
    wall_utc: str
    kind: EventKindName
    source: str
    old: object = None
    new: object = None
    message: str
    """In words (for a parameter event, the parameter's name)."""
    command_id: str | None = None
    """The command this event answers (PATCH, stop, abort, E-stop), if any."""
    document: dict
    """The typed document in its JSON form."""


def event_out(event) -> dict:
    """The EventOut fields of a stored event (app.store.db.Event)."""
    return {"id": event.id, "t_s": event.t_s, "wall_utc": event.wall_utc, "kind": event.kind, "source": event.source,
            "old": event.old, "new": event.new, "message": event.message, "command_id": event.command_id,
            "document": event.document.to_json()}


class SegmentMetrics(BaseModel):
    """Metrics of one segment's analysis window (clinical units; MODEL.md §9), from the recording."""

    name: str
    start_s: float | None = None
    end_s: float | None = None
    metrics: dict | None


class BeatMetrics(BaseModel):
    """Metrics of one complete beat (clinical units; MODEL.md §9), from the recording."""

    beat: int
    start_s: float
    metrics: dict | None


class Acknowledged(BaseModel):
    """The fault an acknowledgement cleared (None if none was latched)."""

    model_config = ConfigDict(json_schema_extra={"examples": [{"cleared": {
        "run_id": "20261213T151504Z-3fa2c1", "t_s": 7.2, "cause": "E-stop: requested", "signal": None}}]})

    cleared: dict | None


class EstopAccepted(BaseModel):
    """The E-stop flag is set; the engine reads it at the start of its next step, and its fault echoes command_id."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "estop": True, "run_id": "20261213T151504Z-3fa2c1", "command_id": "5f0c6e1d2b3a4c59a8e7d6c5b4a39281"}]})

    estop: Literal[True] = True
    run_id: str | None
    """The run that was active, if any."""
    command_id: str
    """32 hex digits (uuid4): the engine's fault for this press echoes it (as does the latch between runs)."""
