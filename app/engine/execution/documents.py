"""The run-document stream: one enum of event kinds, one dataclass per kind, one JSON form for all of them.

After Bluesky's event model (../shared/notes/run-documents.md), with our names: a run's `start` document
says everything known before data flows (protocol, revision, design, controller, realism, condition,
dt, seed, software version and the telemetry schema, each column with its unit); every later document
names the run and what happened, and a `stop` document says how it ended. The engine emits them, the
run manager stores them (app/store/db.py, events table) and publishes them (app/runtime/feed.py, SSE and
the WebSocket), each in the one form `to_json()` gives and `from_json()` reads back.

Kinds (one name means one thing everywhere):

    start         the run's start document (stored in the run record; first on the feed, in the ring's header)
    state         a run-state transition (old -> new), echoing the stop/abort command that asked for it
    parameter     a live change the engine applied (old -> new), echoing its command id
    rejected      a live change the engine refused (why), echoing its command id
    fault         a latched trip (cause, signal), echoing the E-stop's command id when that was the cause
    engine_error  the engine could not set up, or its loop raised (phase setup | run)
    warning       an engine warning that did not stop the run (suction, missed deadlines)
    alarm         the safety supervisor's warning mask changed (live feed only)
    estop         the E-stop was pressed (who, its command id)
    acknowledged  a latched fault was acknowledged (by the operator, or confirmed by the engine)
    report        the engine's final report (state, steps, loop timing, trip, link, scheduling)
    metrics       one analysis window's metrics (MODEL.md §9)
    recording     about the recording (its extent found on recovery)
    stop          how the run ended: final state, fault cause, rows recorded and missed

Command ids: uuid4 hex, made by the run manager when it accepts a command (not a per-server counter: ids
stay unique across server restarts and across the processes that write one database, so a stored id never
names two commands; making one takes no lock, so the E-stop's handler stays lock-free).

Events written by earlier versions (before these kinds: engine `rejected` stored as `operator`, `report` as
`timing`, warnings as `alarm`) are renamed by the store's migration 2 and read by `from_legacy`.
"""

import dataclasses
import uuid
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, ClassVar


class EventKind(StrEnum):
    """Kinds of run document (module docstring)."""

    START = "start"
    STATE = "state"
    PARAMETER = "parameter"
    REJECTED = "rejected"
    FAULT = "fault"
    ENGINE_ERROR = "engine_error"
    WARNING = "warning"
    ALARM = "alarm"
    ESTOP = "estop"
    ACKNOWLEDGED = "acknowledged"
    REPORT = "report"
    METRICS = "metrics"
    RECORDING = "recording"
    STOP = "stop"


def new_command_id() -> str:
    """A command's id: 32 hex digits of uuid4 (module docstring)."""
    return uuid.uuid4().hex


@dataclass(frozen=True, kw_only=True)
class RunEvent:
    """Fields every document has: the run, run time t_s (s, None when not tied to a step) and who caused it."""

    kind: ClassVar[EventKind]
    run_id: str | None = None
    t_s: float | None = None
    source: str = ""

    def for_run(self, run_id: str) -> "RunEvent":
        """This document, naming run_id (the engine does not know its run's id)."""
        return dataclasses.replace(self, run_id=run_id)

    def to_json(self) -> dict:
        """The JSON form: {"kind": ..., every field}."""
        return {"kind": self.kind.value, **dataclasses.asdict(self)}

    TEXT: ClassVar[str] = "{message}"
    """The document in words for a person (the events table's message), formatted with its fields."""

    @property
    def text(self) -> str:
        """One line for a person (TEXT with this document's fields)."""
        return self.TEXT.format(**self.__dict__)


@dataclass(frozen=True, kw_only=True)
class Start(RunEvent):
    """Everything known before the run's data flows."""

    kind: ClassVar[EventKind] = EventKind.START
    protocol: str
    revision: str
    design: str
    """Rig design: sota (gear pump backflow) or atraumatic (pinch valve), thesis §2.2."""
    controller: str
    realism: dict
    condition: str | None
    """The first patient segment's condition (None if the protocol starts with explicit references)."""
    segments: list = field(default_factory=list)
    """[{name, duration_s, condition}] in order."""
    dt_s: float
    seed: int
    driver: str = "sim"
    paced: bool = True
    software_version: str = ""
    signals: list = field(default_factory=list)
    """The telemetry schema: [[column, unit], ...] in ring order (SI units, app/engine/execution/step.py)."""
    TEXT: ClassVar[str] = "{protocol}@{revision} on the {design} rig, {controller}"


@dataclass(frozen=True, kw_only=True)
class State(RunEvent):
    kind: ClassVar[EventKind] = EventKind.STATE
    old: str
    new: str
    message: str = ""
    command_id: str | None = None
    fault_cause: str | None = None
    """Why the run faulted (a transition to faulted)."""


@dataclass(frozen=True, kw_only=True)
class Parameter(RunEvent):
    kind: ClassVar[EventKind] = EventKind.PARAMETER
    name: str
    """A live parameter (limits.LIVE_PARAMETERS), the condition or pressure_learning."""
    old: Any
    new: Any
    command_id: str | None = None
    TEXT: ClassVar[str] = "{name}"


@dataclass(frozen=True, kw_only=True)
class Rejected(RunEvent):
    kind: ClassVar[EventKind] = EventKind.REJECTED
    name: str | None
    value: Any = None
    message: str
    command_id: str | None = None


@dataclass(frozen=True, kw_only=True)
class Fault(RunEvent):
    kind: ClassVar[EventKind] = EventKind.FAULT
    message: str
    signal: str | None = None
    command_id: str | None = None
    """The E-stop's command id when an E-stop caused the trip."""


@dataclass(frozen=True, kw_only=True)
class EngineError(RunEvent):
    kind: ClassVar[EventKind] = EventKind.ENGINE_ERROR
    message: str
    phase: str = "run"
    """setup (the run never started) or run."""


@dataclass(frozen=True, kw_only=True)
class EngineWarning(RunEvent):
    kind: ClassVar[EventKind] = EventKind.WARNING
    message: str


@dataclass(frozen=True, kw_only=True)
class Alarm(RunEvent):
    kind: ClassVar[EventKind] = EventKind.ALARM
    warn_mask: int
    """The safety supervisor's warning bits (safety.py)."""
    TEXT: ClassVar[str] = "warning mask {warn_mask:#x}"


@dataclass(frozen=True, kw_only=True)
class Estop(RunEvent):
    kind: ClassVar[EventKind] = EventKind.ESTOP
    command_id: str | None = None
    TEXT: ClassVar[str] = "E-stop pressed by {source}"


@dataclass(frozen=True, kw_only=True)
class Acknowledged(RunEvent):
    kind: ClassVar[EventKind] = EventKind.ACKNOWLEDGED
    cause: str | None
    """The fault cleared (None: nothing was latched)."""
    command_id: str | None = None

    @property
    def text(self) -> str:
        return "nothing to acknowledge" if self.cause is None else f"fault acknowledged: {self.cause}"


@dataclass(frozen=True, kw_only=True)
class Report(RunEvent):
    kind: ClassVar[EventKind] = EventKind.REPORT
    state: str
    steps: int
    timing: dict | None
    """Loop timing summary (timing.LoopTiming.summary)."""
    trip: dict | None = None
    link: dict | None = None
    scheduling: str = ""
    TEXT: ClassVar[str] = "{steps} steps"


@dataclass(frozen=True, kw_only=True)
class Metrics(RunEvent):
    kind: ClassVar[EventKind] = EventKind.METRICS
    window: dict
    """{name, start_s, end_s, metrics} of one analysis window (metrics.py, clinical units)."""
    TEXT: ClassVar[str] = "metrics {window[name]}"


@dataclass(frozen=True, kw_only=True)
class Recording(RunEvent):
    kind: ClassVar[EventKind] = EventKind.RECORDING
    message: str
    data: dict | None = None


@dataclass(frozen=True, kw_only=True)
class Stop(RunEvent):
    kind: ClassVar[EventKind] = EventKind.STOP
    state: str
    fault_cause: str | None = None
    rows_written: int | None = None
    rows_missed: int | None = None
    recording_error: str | None = None
    TEXT: ClassVar[str] = "run {state}: {rows_written} rows written, {rows_missed} missed"


DOCUMENTS: dict[EventKind, type[RunEvent]] = {cls.kind: cls for cls in (
    Start, State, Parameter, Rejected, Fault, EngineError, EngineWarning, Alarm, Estop, Acknowledged, Report, Metrics,
    Recording, Stop)}
"""The dataclass of each kind."""
assert set(DOCUMENTS) == set(EventKind), "every kind has its dataclass"


def from_json(document: dict) -> RunEvent:
    """The typed document of a JSON form (to_json's); ValueError naming the kind or the field if it is not one."""
    try:
        cls = DOCUMENTS[EventKind(document["kind"])]
    except (KeyError, ValueError):
        raise ValueError(f"not a run document: kind {document.get('kind')!r} (allowed: "
                         f"{', '.join(k.value for k in EventKind)})") from None
    names = {f.name for f in dataclasses.fields(cls)}
    try:
        return cls(**{k: v for k, v in document.items() if k in names})
    except TypeError as error:
        raise ValueError(f"{cls.kind.value} document: {error}") from None


def from_legacy(kind: str, source: str, t_s: float | None, old, new, message: str, data) -> RunEvent:
    """A document of an event stored before these kinds (events.format 1), from its columns; kind as migration 2
    renamed it (app/store/db.py)."""
    common = {"t_s": t_s, "source": source}
    match EventKind(kind):
        case EventKind.STATE:
            return State(**common, old=old, new=new, message=message, fault_cause=(data or {}).get("fault_cause"))
        case EventKind.PARAMETER:
            return Parameter(**common, name=message, old=old, new=new)
        case EventKind.REJECTED:
            return Rejected(**common, name=None, message=message)
        case EventKind.FAULT:
            return Fault(**common, message=message, signal=(data or {}).get("signal"))
        case EventKind.WARNING:
            return EngineWarning(**common, message=message)
        case EventKind.ESTOP:
            return Estop(**common)
        case EventKind.ACKNOWLEDGED:
            cause = message.removeprefix("fault acknowledged: ") if message.startswith("fault acknowledged") else None
            return Acknowledged(**common, cause=cause)
        case EventKind.REPORT:
            steps = int(message.split()[0]) if message.split() and message.split()[0].isdigit() else 0
            return Report(**common, state="", steps=steps, timing=data)
        case EventKind.METRICS:
            return Metrics(**common, window=data or {})
        case _:
            return Recording(**common, message=message, data=data if isinstance(data, dict) else None)
