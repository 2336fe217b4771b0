"""Runs on the parent side: start a run in an engine process, record it, log it, stop it, survive its crash.

`RunManager` owns the run store (SQLite) and, per run, the shared-memory telemetry ring buffer, the
recorder thread (Arrow IPC files under `<data dir>/runs/<run id>/`), a live metrics reader, and a
monitor thread that writes the engine's events to the store and notices when the engine process
dies. One run at a time: a second start while a run is active raises `RunActive`. A latched fault
(trip) outlives its run: no run starts until an operator acknowledges it.

Listeners (the API's SSE stream) `subscribe()` to the run events as they arrive from the engine
(app/runtime/feed.py: bounded queues, the oldest dropped when a listener falls behind).
`telemetry_since(seq)` reads the active run's ring buffer for live views, safe against the run
ending under the reader.
"""

import multiprocessing as mp
import os
import queue
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from app.drivers.base import check_driver_spec
from app.engine.limits import ENGINE_STEP_S
from app.engine.execution.loop import Command
from app.engine.execution.step import telemetry_signals
from app.engine.execution.program import PROGRAM_SIGNALS
from app.engine.protocols.protocol import parse_protocol
from app.engine.plant.rig_params import NOMINAL_RIG
from app.engine.execution.run_state import RunState
from app.engine.execution.safety import SafetyLimits
from app.engine.execution.telemetry import TelemetryBuffer
from app.engine.execution.timing import OverrunPolicy
from app.runtime.engine_process import RunSpec, engine_main, estop_source
from app.runtime.feed import EventFeed, Subscription
from app.engine.execution.run_metrics import RunMetrics
from app.store.db import RunStore
from app.store.recording import Recorder, open_recording

TELEMETRY_SECONDS = 10.0
"""Length of the telemetry ring buffer, s of engine steps (the recorder and live views read behind it)."""
MONITOR_POLL_S = 0.05
"""How often the monitor thread looks at the engine process while no event arrives, s."""
ESTOP_WHO_BYTES = 96
"""Room for who pressed the E-stop, bytes of UTF-8 in shared memory (a token's name and label)."""
RECORDING_FLOAT32 = ("exec_s", "late_s")
"""Signals recorded in single precision (timing figures need no more)."""
RECORDINGS_DIR = "runs"
"""Subdirectory of the data directory holding one recording directory per run id."""
LIVE_TIMING_S = 1.0
"""Window of the newest telemetry rows the live timing health is computed over, s."""


class RunActive(RuntimeError):
    """A run is already active; only one runs at a time."""


class FaultLatched(RuntimeError):
    """A fault is latched and must be acknowledged before the next run."""


@dataclass
class ActiveRun:
    """Everything the parent holds for the run in progress."""

    run_id: str
    design: str
    process: mp.Process
    commands: object
    events: object
    telemetry: TelemetryBuffer
    recorder: Recorder
    metrics: RunMetrics
    segments: tuple = ()
    """Names of the protocol's segments, in order."""
    state: RunState = RunState.IDLE
    t_s: float = 0.0
    """Run time of the newest telemetry row seen, s."""
    report: dict | None = None
    finished: threading.Event = field(default_factory=threading.Event)
    follower: threading.Thread | None = None
    """The live metrics reader; joined before the run's metrics are closed."""
    notes: queue.SimpleQueue = field(default_factory=queue.SimpleQueue)
    """Events requested by callers that must not wait for the database (E-stop); the monitor logs them."""
    telemetry_lock: threading.Lock = field(default_factory=threading.Lock)
    """Held while live views read the telemetry and while the monitor closes it."""
    recorder_fault_sent: bool = False
    """The engine was told that the recorder failed (once)."""


class RunManager:
    """Start, watch and end runs (module docstring)."""

    def __init__(self, data_dir: str | os.PathLike, driver: str = "sim", safety: SafetyLimits = SafetyLimits(),
                 policy: OverrunPolicy = OverrunPolicy()) -> None:
        self.data_dir = Path(data_dir)
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.store = RunStore(self.data_dir / "hmcl.sqlite")
        self.driver, self.safety, self.policy = driver, safety, policy
        self._context = mp.get_context("spawn")
        self._estop = self._context.Value("b", 0, lock=False)
        self._estop_who = self._context.Array("c", ESTOP_WHO_BYTES, lock=False)
        """Who pressed the E-stop last, UTF-8 in shared memory: the engine names them in its trip, the manager in
        a fault it latches itself."""
        self._lock = threading.Lock()
        self.active: ActiveRun | None = None
        self.latched_fault: dict | None = None
        """The trip of the last faulted run until an operator acknowledges it."""
        self._feed = EventFeed()
        for run_id in self.store.recovered:
            self._log_recovered_extent(run_id)

    def _log_recovered_extent(self, run_id: str) -> None:
        """For a run the store marked aborted on opening: log where its recording ends (the run's length)."""
        try:
            t_last_s = open_recording(self.recording_dir(run_id)).t_last_s
        except (FileNotFoundError, OSError):
            t_last_s = None
        message = ("no recorded rows" if t_last_s is None
                   else f"recording kept up to {t_last_s:.3f} s of run time, read on recovery")
        self.store.log_event(run_id, "recording", source="store", t_s=t_last_s, message=message)

    def recording_dir(self, run_id: str) -> Path:
        """Where a run's recording lives."""
        return self.data_dir / RECORDINGS_DIR / run_id

    def subscribe(self, maxsize: int = 1000) -> Subscription:
        """A queue of the run events from now on: dicts {kind, run_id, ...fields} (app/runtime/feed.py)."""
        return self._feed.subscribe(maxsize)

    def unsubscribe(self, subscription: Subscription) -> None:
        """Stop delivering events to a subscription."""
        self._feed.unsubscribe(subscription)

    def start(self, protocol_text: str, *, protocol_name: str | None = None, revision: str = "file",
              source: str = "<protocol>", design: str | None = None, controller: str | None = None,
              seed: int | None = None, driver: str | None = None, operator: str = "local", notes: str = "",
              paced: bool = True, faults: tuple = ()) -> str:
        """Validate the protocol, create the run record and start the engine process; return the run id."""
        protocol = parse_protocol(protocol_text, source)
        design = design or protocol.rig
        controller = controller or protocol.controller.kind
        seed = protocol.realism.seed if seed is None else seed
        driver = check_driver_spec(driver or self.driver)
        with self._lock:
            if self.active is not None and not self.active.finished.is_set():
                raise RunActive(f"run {self.active.run_id} is {self.active.state.value}")
            if self.latched_fault is None and self._estop.value:
                self._latch_estop()
            if self.latched_fault is not None:
                raise FaultLatched(f"fault latched: {self.latched_fault['cause']} — acknowledge it first")
            settings = {"design": design, "controller": controller, "seed": seed, "paced": paced,
                        "driver": driver, "notes": notes, "faults": list(faults), "dt_s": ENGINE_STEP_S,
                        "safety_limits": self.safety.__dict__, "overrun_policy": self.policy.__dict__,
                        "controller_settings": protocol.controller.model_dump(mode="json"),
                        "realism": protocol.realism.model_dump(mode="json")}
            run_id = self.store.create_run(protocol_name=protocol_name or protocol.name, protocol_revision=revision,
                                           protocol_text=protocol_text, settings=settings, rig_design=design,
                                           driver=driver, operator=operator)
            capacity = int(TELEMETRY_SECONDS / ENGINE_STEP_S)
            telemetry = TelemetryBuffer(telemetry_signals(PROGRAM_SIGNALS), capacity, shared=True)
            recorder = Recorder(telemetry, self.recording_dir(run_id), sample_period_s=ENGINE_STEP_S,
                                float32_signals=RECORDING_FLOAT32,
                                metadata={"run_id": run_id, "design": design, "controller": controller})
            spec = RunSpec(run_id, protocol_text, source, design, controller, seed, driver, paced, telemetry.name,
                           self.safety, self.policy, tuple(faults))
            commands, events = self._context.Queue(), self._context.Queue()
            process = self._context.Process(target=engine_main, name=f"hmcl-engine-{run_id}",
                                            args=(spec, commands, events, self._estop, self._estop_who, os.getpid()),
                                            daemon=True)
            segment_names = [segment.name for segment in protocol.segments]
            active = ActiveRun(run_id, design, process, commands, events, telemetry, recorder,
                               RunMetrics(design, ENGINE_STEP_S, segment_names, NOMINAL_RIG.level_target_m),
                               tuple(segment_names))
            try:
                recorder.start()
                process.start()
            except BaseException as error:  # no engine: undo the recorder and the buffer, end the run's record
                self._undo_start(run_id, recorder, telemetry, error)
                raise
            self.active = active
            if self._estop.value:  # pressed while the run was being created: its first step trips on it
                active.notes.put(("operator", {"source": self._estop_source,
                                               "message": f"E-stop pressed by {self._estop_source}"}))
            active.follower = threading.Thread(target=self._follow_metrics, args=(active,), name="hmcl-metrics",
                                               daemon=True)
            active.follower.start()
            threading.Thread(target=self._monitor, args=(active,), name="hmcl-monitor", daemon=True).start()
        self._feed.publish({"kind": "created", "run_id": run_id, "protocol": protocol_name or protocol.name,
                            "revision": revision, "operator": operator})
        return run_id

    def _undo_start(self, run_id: str, recorder: Recorder, telemetry: TelemetryBuffer, error: BaseException) -> None:
        """The engine process could not start: stop the recorder, free the buffer, record the run as faulted."""
        if recorder.is_alive():
            try:
                recorder.stop()
            except RuntimeError:
                pass  # its own failure is not the one to report
        telemetry.close()
        cause = f"the engine process could not start: {type(error).__name__}: {error}"
        self.store.set_state(run_id, RunState.FAULTED, source="manager", message=cause, fault_cause=cause)

    # -- requests -------------------------------------------------------------------------------------------

    def estop(self, source: str) -> None:
        """E-stop: set the shared flag the engine reads every step; who asked is logged by the monitor.

        Never blocks: no lock, no database write in the caller's thread.
        """
        self._estop_who.value = source.encode("utf-8", "replace")[:ESTOP_WHO_BYTES - 1]
        self._estop.value = 1  # stays set until acknowledged: an engine starting later still reads it
        run = self.active
        if run is not None and not run.finished.is_set():
            run.notes.put(("operator", {"source": source, "message": f"E-stop pressed by {source}"}))
        elif self.latched_fault is None:  # pressed between runs: no run starts until someone acknowledges it
            self._latch_estop()
        self._feed.publish({"kind": "estop", "run_id": None if run is None else run.run_id, "source": source})

    @property
    def _estop_source(self) -> str:
        """Who pressed the E-stop last ("an operator" before anyone did)."""
        return estop_source(self._estop_who)

    def _latch_estop(self) -> None:
        """Latch an E-stop that no engine took (pressed between runs, or as a run ended)."""
        self.latched_fault = {"run_id": None, "t_s": 0.0, "cause": f"E-stop pressed by {self._estop_source} "
                              "while no run was active", "signal": None}

    def _send(self, kind: str, source: str, name: str | None = None, value=None) -> None:
        run = self.active
        if run is None or run.finished.is_set():
            raise LookupError("no run is active")
        run.commands.put(Command(kind, source, name, value))

    def stop(self, source: str) -> None:
        """Ask the active run to stop at the next step boundary."""
        self._send("stop", source)

    def abort(self, source: str) -> None:
        """Abort the active run at once (safe state)."""
        self._send("abort", source)

    def change(self, name: str, value, source: str) -> None:
        """Live change (validated and ramped by the program; a rejection is logged as an event)."""
        self._send("change", source, name, value)

    def acknowledge(self, source: str) -> dict | None:
        """Clear the latched fault and the E-stop flag; returns the fault that was cleared."""
        cleared, self.latched_fault = self.latched_fault, None
        self._estop.value = 0
        run = self.active
        if run is not None and not run.finished.is_set():
            run.commands.put(Command("ack", source))
        if cleared is not None and run is not None:
            self.store.log_event(run.run_id, "operator", source=source, message=f"fault acknowledged: {cleared['cause']}")
        self._feed.publish({"kind": "acknowledged", "run_id": None if cleared is None else cleared["run_id"],
                            "source": source, "cause": None if cleared is None else cleared["cause"]})
        return cleared

    def wait(self, run_id: str, timeout: float | None = None) -> bool:
        """Block until the run has ended and its recording is closed; True if it has."""
        run = self.active
        if run is None or run.run_id != run_id:
            return True
        return run.finished.wait(timeout)

    def status(self) -> dict:
        """State of the active (or last) run, its latest beat metrics, and the latched fault."""
        run = self.active
        if run is None:
            return {"run_id": None, "state": RunState.IDLE.value, "latched_fault": self.latched_fault}
        return {"run_id": run.run_id, "state": run.state.value, "t_s": run.t_s,
                "latest_beat": run.metrics.latest_beat, "latched_fault": self.latched_fault,
                "report": run.report}

    def telemetry_since(self, seq: int | None, max_rows: int | None = None):
        """(run id, signals, rows, next_seq, missed) of the active run's telemetry from seq on (None: from now on).

        None when no run is active or its telemetry is closed; a seq beyond the buffer's count starts
        from now on (a new run restarted the numbering).
        """
        run = self.active
        if run is None or run.finished.is_set():
            return None
        with run.telemetry_lock:
            telemetry = run.telemetry
            if telemetry.header is None:
                return None
            count = telemetry.count
            start = count if seq is None or seq > count else seq
            rows, next_seq, missed = telemetry.read_since(start, max_rows)
            return run.run_id, telemetry.signals, rows, next_seq, missed

    def live_state(self) -> dict | None:
        """The active run's segment, timing health and safety state from its newest telemetry, or None."""
        run = self.active
        if run is None or run.finished.is_set():
            return None
        with run.telemetry_lock:
            if run.telemetry.header is None:
                return None
            signals, rows = run.telemetry.signals, run.telemetry.latest(int(LIVE_TIMING_S / ENGINE_STEP_S))
        if not len(rows):
            return None
        names = [name for name, _ in signals]
        last = rows[-1]
        segment = int(last[names.index("segment_index")])
        late = rows[:, names.index("late_s")]
        execution = rows[:, names.index("exec_s")]
        return {"segment_index": segment,
                "segment": run.segments[segment] if 0 <= segment < len(run.segments) else None,
                "timing": {"window_s": len(rows) * ENGINE_STEP_S, "exec_mean_us": float(execution.mean() * 1e6),
                           "exec_max_us": float(execution.max() * 1e6), "late_max_us": float(late.max() * 1e6),
                           "late_steps": int((late > ENGINE_STEP_S).sum())},
                "safety": {"tripped": bool(last[names.index("tripped")]),
                           "warn_mask": int(last[names.index("warn_mask")])}}

    def system_state(self) -> dict:
        """Engine, driver, active run, its live timing health, and the latched fault (JSON values)."""
        run = self.active
        active = run is not None and not run.finished.is_set()
        engine = ("starting" if run.state is RunState.IDLE else run.state.value) if active else (
            "faulted" if self.latched_fault else "idle")
        return {"engine": engine,
                "driver": self.driver, "run_id": run.run_id if active else None,
                "live": self.live_state() if active else None, "latched_fault": self.latched_fault,
                "estop": bool(self._estop.value)}

    # -- threads --------------------------------------------------------------------------------------------

    def _on_event(self, run: ActiveRun, kind: str, fields: dict) -> None:
        self._record_event(run, kind, fields)
        self._feed.publish({**fields, "kind": kind, "run_id": run.run_id})

    def _record_event(self, run: ActiveRun, kind: str, fields: dict) -> None:
        store, run_id = self.store, run.run_id
        if kind == "state":
            run.state = RunState(fields["new"])
            store.set_state(run_id, run.state, source=fields["source"], t_s=fields["t_s"],
                            message=fields.get("message", ""),
                            fault_cause=fields.get("message") if run.state is RunState.FAULTED else None)
        elif kind == "parameter":
            store.log_event(run_id, "parameter", source=fields["source"], t_s=fields["t_s"], old=fields["old"],
                            new=fields["new"], message=fields["name"])
        elif kind == "fault":
            self.latched_fault = {"run_id": run_id, "t_s": fields["t_s"], "cause": fields["message"],
                                  "signal": fields.get("signal")}
            store.log_event(run_id, "fault", source=fields["source"], t_s=fields["t_s"], message=fields["message"],
                            data={"signal": fields.get("signal")})
        elif kind in ("rejected", "operator"):
            store.log_event(run_id, "operator", source=fields["source"], t_s=fields["t_s"], message=fields["message"])
        elif kind == "warning":
            store.log_event(run_id, "alarm", source=fields["source"], t_s=fields["t_s"], message=fields["message"])
        elif kind == "report":
            run.report = fields
            store.log_event(run_id, "timing", source="engine", t_s=fields["t_s"], data=fields["timing"],
                            message=f"{fields['steps']} steps")
        elif kind in ("setup_failed", "engine_error"):
            self.latched_fault = {"run_id": run_id, "t_s": 0.0, "cause": fields["message"], "signal": None}
            store.log_event(run_id, "fault", source="engine", message=fields["message"])
            if not run.state.terminal:
                run.state = RunState.FAULTED
                store.set_state(run_id, RunState.FAULTED, source="engine", message=fields["message"],
                                fault_cause=fields["message"])

    def _monitor(self, run: ActiveRun) -> None:
        """Write the engine's events to the store until the process ends; then close the run's books."""
        while True:
            self._log_notes(run)
            if run.recorder.error is not None and not run.recorder_fault_sent:
                run.recorder_fault_sent = True  # data that cannot be kept ends the run in the safe state
                run.commands.put(Command("fault", "recorder", "recording failed", str(run.recorder.error)))
            try:
                kind, fields = run.events.get(timeout=MONITOR_POLL_S)
            except queue.Empty:
                if not run.process.is_alive():
                    break
                continue
            self._on_event(run, kind, fields)
        self._log_notes(run)
        while True:  # events still in the pipe after the process ended
            try:
                kind, fields = run.events.get(timeout=MONITOR_POLL_S)
            except queue.Empty:
                break
            self._on_event(run, kind, fields)
        run.process.join()
        if not run.state.terminal:
            message = f"engine process ended with exit code {run.process.exitcode} during the run"
            run.state = RunState.ABORTED
            self.store.set_state(run.run_id, RunState.ABORTED, source="monitor", t_s=run.t_s, message=message)
        try:
            self._close_books(run)
        finally:  # whatever failed there, the manager takes the next run and its E-stops
            if self._estop.value and self.latched_fault is None:
                self._latch_estop()
            with run.telemetry_lock:
                run.telemetry.close()
            run.finished.set()
            self._feed.publish({"kind": "finished", "run_id": run.run_id, "state": run.state.value})

    def _close_books(self, run: ActiveRun) -> None:
        """After the engine process ended: last rows, recording closed, metrics and recorder counts logged."""
        run.follower.join()  # it takes the last rows, then ends
        try:
            run.recorder.stop()
        except RuntimeError:  # its cause is run.recorder.error, logged below
            if self.latched_fault is None:
                self.latched_fault = {"run_id": run.run_id, "t_s": run.t_s, "signal": None,
                                      "cause": f"recording failed: {run.recorder.error}"}
        run.metrics.close()
        for window in run.metrics.windows:
            self.store.log_event(run.run_id, "recording", source="metrics", t_s=run.t_s,
                                 message=f"metrics {window['name']}", data=window)
        self.store.log_event(run.run_id, "recording", source="recorder", t_s=run.t_s,
                             message=f"{run.recorder.rows_written} rows written, {run.recorder.rows_missed} missed",
                             data={"rows_written": run.recorder.rows_written, "rows_missed": run.recorder.rows_missed,
                                   "error": None if run.recorder.error is None else str(run.recorder.error)})

    def _log_notes(self, run: ActiveRun) -> None:
        """Write the events callers queued on the run (ActiveRun.notes)."""
        while True:
            try:
                kind, fields = run.notes.get_nowait()
            except queue.Empty:
                return
            self.store.log_event(run.run_id, kind, **fields)

    def _follow_metrics(self, run: ActiveRun) -> None:
        """Feed the live per-beat and per-window metrics from the ring buffer while the run lasts."""
        seq = run.telemetry.count
        warn_column, warn_mask = run.telemetry.column("warn_mask"), 0
        while True:
            ended = not run.process.is_alive()  # checked before reading: rows written before the end are read
            rows, seq, _missed = run.telemetry.read_since(seq)
            run.metrics.feed(rows)
            if len(rows):
                run.t_s = float(rows[-1, 0])
                if int(rows[-1, warn_column]) != warn_mask:  # at most one alarm event per poll
                    warn_mask = int(rows[-1, warn_column])
                    self._feed.publish({"kind": "alarm", "run_id": run.run_id, "t_s": run.t_s,
                                        "warn_mask": warn_mask})
            elif ended:
                return
            time.sleep(MONITOR_POLL_S)

    def _metrics_from_recording(self, run_id: str, max_beats_kept: int) -> RunMetrics:
        """A finished run's metrics recomputed from its recording (streamed chunk by chunk)."""
        record = self.store.run(run_id)
        recording = open_recording(self.recording_dir(run_id))
        protocol = parse_protocol(record.protocol_text, record.protocol_name)
        tracker = RunMetrics(record.rig_design, ENGINE_STEP_S, [s.name for s in protocol.segments],
                             NOMINAL_RIG.level_target_m, max_beats_kept)
        for chunk in recording.iter_chunks():
            tracker.feed(chunk)
        tracker.close()
        return tracker

    def segment_metrics(self, run_id: str) -> list[dict]:
        """Per-segment (analysis window) metrics of a finished run, from its recording (O(1) memory)."""
        return self._metrics_from_recording(run_id, max_beats_kept=1).windows

    def beat_metrics(self, run_id: str, last: int = 100_000) -> list[dict]:
        """Per-beat metrics of a finished run, from its recording: the last `last` beats, oldest first."""
        return self._metrics_from_recording(run_id, max_beats_kept=last).beats

    def close(self) -> None:
        """Abort a run still active, wait for it, close the store (again after a second call)."""
        run = self.active
        if run is not None and not run.finished.is_set():
            run.commands.put(Command("abort", "shutdown"))
            run.finished.wait(10.0)
        self.store.close()
