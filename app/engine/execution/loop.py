"""The engine loop: `read -> patient -> control -> safety -> write -> telemetry` at a fixed step (DESIGN.md).

One `Engine` owns a driver, a step program (the virtual patient and the controller of a run, see
`program.py`), the safety supervisor and the telemetry ring buffer. `run(paced=True)` keeps
absolute deadlines t0 + k dt: it sleeps until shortly before a deadline and spins for the rest;
`run(paced=False)` runs as fast as it computes. The step code is the same in both.

Other threads (or processes) talk to the engine only through its command queue, applied at step
boundaries (at most `MAX_COMMANDS_PER_STEP` per step, never waiting), and through `estop()`, which
sets a flag that the next step reads before anything else: an E-stop never queues behind other
requests. Everything the engine reports goes out through `emit(kind, **fields)`, a non-blocking
callback (a queue's put_nowait), and the telemetry ring buffer.

Overruns: a step that starts one or more periods late has missed cycles; the loop counts them
(timing.LoopTiming), re-aligns to the next deadline instead of catching up, and faults the run when
the overrun policy says so. Run time advances by dt per executed step.

A clocked driver (a real-time target that samples at its own 2 kHz) is the clock instead: each step
waits for the target's next frame, at most one period, so two free-running clocks never drift
apart; lateness is then how far a period stretched beyond dt.
"""

import math
import queue
import time
from dataclasses import dataclass
from typing import Any, Callable, Protocol

import numpy as np

from app.engine import frames as F
from app.engine.execution.run_state import RunState, transition
from app.engine.execution.safety import SafetySupervisor
from app.engine.execution.timing import LoopTiming, OverrunPolicy

SPIN_S = 200e-6
"""The last part of each period is spent spinning on the clock instead of sleeping, s."""

WARMUP_STEPS = 20
"""The first steps load every numba kernel (tens of ms): they run, unpaced and untimed, before the clock starts."""

MAX_COMMANDS_PER_STEP = 4
"""Queued commands applied per step at most, so a burst of requests cannot stretch a step."""

ENGINE_SIGNALS = (("t_s", "s"), ("exec_s", "s"), ("late_s", "s"), ("tripped", "1"), ("warn_mask", "1"))
"""Columns the engine itself writes at the start of every telemetry row."""
E_T, E_EXEC, E_LATE, E_TRIPPED, E_WARN = range(len(ENGINE_SIGNALS))


def telemetry_signals(program_signals) -> tuple:
    """Full telemetry schema: engine columns, the sensor frame, the actuator frame, then the program's."""
    sensors = tuple((f"sensor_{name}", unit) for name, unit in F.SENSOR_SIGNALS)
    actuators = tuple((f"command_{name}", unit) for name, unit in F.ACTUATOR_SIGNALS)
    return ENGINE_SIGNALS + sensors + actuators + tuple(program_signals)


SENSOR_COLUMN0 = len(ENGINE_SIGNALS)
ACTUATOR_COLUMN0 = SENSOR_COLUMN0 + F.N_SENSORS
PROGRAM_COLUMN0 = ACTUATOR_COLUMN0 + F.N_ACTUATORS


class StepProgram(Protocol):
    """What a run does each step between reading the sensors and the safety layer."""

    signals: tuple
    """(name, unit) of the columns `step` fills in its slice of the telemetry row."""

    def step(self, t_s: float, sensors: np.ndarray, command: np.ndarray, row: np.ndarray) -> bool:
        """Compute the actuator frame from the sensor frame; fill row; return False once the run is complete."""

    def change(self, name: str, value: Any) -> tuple[Any, Any]:
        """Apply a validated live change (ramped where a step would be unsafe); return (old, new)."""


class Driver(Protocol):
    """The hardware interface the engine uses (app/drivers/base.py)."""

    def read(self) -> tuple[np.ndarray | None, int]: ...
    def write(self, command: np.ndarray) -> None: ...
    def safe_state(self) -> None: ...


@dataclass(frozen=True)
class Command:
    """A request to the engine: kind is stop | abort | ack | change | fault (name: its cause, value: the detail);
    source names who asked."""

    kind: str
    source: str
    name: str | None = None
    value: Any = None


@dataclass
class EngineReport:
    """How a run ended."""

    state: RunState
    steps: int
    t_s: float
    timing: dict
    trip: Any = None


class Engine:
    """Runs one program against one driver until it completes, is stopped or aborted, or faults."""

    def __init__(self, driver: Driver, program: StepProgram, supervisor: SafetySupervisor, telemetry,
                 dt_s: float, policy: OverrunPolicy = OverrunPolicy(),
                 emit: Callable[..., None] | None = None, estop_flag=None) -> None:
        """estop_flag: optional object whose truth value is read every step (a flag in shared memory set
        by another process), its `source` (if it has one) naming who pressed it; while true the supervisor
        holds an E-stop."""
        self.driver, self.program, self.supervisor, self.telemetry = driver, program, supervisor, telemetry
        self.dt_s = dt_s
        self.timing = LoopTiming(dt_s, policy)
        self.commands: queue.SimpleQueue = queue.SimpleQueue()
        self._emit = emit or (lambda kind, **fields: None)
        self.state = RunState.IDLE
        self._estop_source: str | None = None
        self._estop_flag = estop_flag
        self._overrun_detail: str | None = None
        """Set when the overrun policy asks for a fault: the next step latches it before it writes anything."""
        self._row = np.zeros(PROGRAM_COLUMN0 + len(program.signals))
        self._command = np.zeros(F.N_ACTUATORS)

    def estop(self, source: str) -> None:
        """E-stop from any thread: the next step trips before it does anything else."""
        self._estop_source = source

    def submit(self, command: Command) -> None:
        """Queue a command for the next step boundary (never blocks)."""
        self.commands.put_nowait(command)

    def _set_state(self, target: RunState, t_s: float, source: str, reason: str = "") -> None:
        old = self.state
        self.state = transition(old, target)
        self._emit("state", t_s=t_s, source=source, old=old.value, new=target.value, message=reason)

    def _apply_commands(self, t_s: float) -> None:
        for _ in range(MAX_COMMANDS_PER_STEP):
            try:
                command = self.commands.get_nowait()
            except queue.Empty:
                return
            if command.kind == "stop" and self.state is RunState.RUNNING:
                self._set_state(RunState.STOPPING, t_s, command.source, "stop requested")
            elif command.kind == "abort" and not self.state.terminal:
                self._set_state(RunState.ABORTED, t_s, command.source, "abort requested")
            elif command.kind == "ack":
                cleared = self.supervisor.acknowledge()  # None, and nothing reset, while no trip is latched
                self._emit("operator", t_s=t_s, source=command.source,
                           message=f"fault acknowledged: {cleared.cause}" if cleared else "nothing to acknowledge")
            elif command.kind == "fault":  # a fault found outside the engine (the recorder failed): latched now
                self.supervisor.trip_external(t_s, command.name, f"{command.value} (from {command.source})")
            elif command.kind == "change":
                try:
                    old, new = self.program.change(command.name, command.value)
                except ValueError as error:
                    self._emit("rejected", t_s=t_s, source=command.source, message=str(error))
                else:
                    self._emit("parameter", t_s=t_s, source=command.source, name=command.name, old=old, new=new)

    def _step(self, t_s: float, late_s: float) -> None:
        """One period: E-stop flag, a pending overrun fault, commands, read, program, safety, write, telemetry.

        A trip latched anywhere in the step (sensor checks, E-stop, the overrun policy, a non-finite command)
        makes this step's one actuator frame the safe state and its telemetry row says so. A frame the
        supervisor does not pass (a signal invalid for fewer periods than the watchdog allows) does not
        reach the program: the last command holds, as for a lost frame."""
        started = time.perf_counter()
        supervisor, row, command = self.supervisor, self._row, self._command
        trip_before = supervisor.trip
        if self._estop_source is not None:
            supervisor.estop(self._estop_source)
            self._estop_source = None
        if self._estop_flag is not None and self._estop_flag and not supervisor.tripped:
            supervisor.estop(getattr(self._estop_flag, "source", "an operator"))
        if self._overrun_detail is not None:
            supervisor.trip_external(t_s, "overrun policy", self._overrun_detail)
            self._overrun_detail = None
        self._apply_commands(t_s)
        sensors, validity = self.driver.read()
        supervisor.check(t_s, sensors, validity)
        if sensors is not None:
            row[SENSOR_COLUMN0:ACTUATOR_COLUMN0] = sensors
        else:
            row[SENSOR_COLUMN0:ACTUATOR_COLUMN0] = math.nan
        if supervisor.frame_usable and not self.program.step(t_s, sensors, command, row[PROGRAM_COLUMN0:]) and \
                self.state is RunState.RUNNING:
            self._set_state(RunState.STOPPING, t_s, "engine", "protocol complete")
        supervisor.apply(t_s, command)
        self.driver.write(command)
        trip = supervisor.trip if supervisor.trip is not trip_before else None
        if trip is not None:
            self._emit("fault", t_s=t_s, source="safety", message=f"{trip.cause}: {trip.detail}",
                       signal=trip.signal)
            if not self.state.terminal:
                self._set_state(RunState.FAULTED, t_s, "safety", f"{trip.cause}: {trip.detail}")
        row[E_T] = t_s
        row[E_LATE] = late_s
        row[E_TRIPPED] = 1.0 if supervisor.tripped else 0.0
        row[E_WARN] = supervisor.warn_mask
        row[ACTUATOR_COLUMN0:PROGRAM_COLUMN0] = command
        row[E_EXEC] = time.perf_counter() - started
        self.telemetry.write(row)

    def _fault_now(self, t_s: float, cause: str, detail: str) -> None:
        """Latch a trip raised by the engine itself and send the safe state at once."""
        self.supervisor.trip_external(t_s, cause, detail)
        self.supervisor.apply(t_s, self._command)
        self.driver.write(self._command)
        self._emit("fault", t_s=t_s, source="engine", message=f"{cause}: {detail}", signal=None)
        self._set_state(RunState.FAULTED, t_s, "engine", f"{cause}: {detail}")

    def run(self, paced: bool = True, max_steps: int | None = None) -> EngineReport:
        """Run until the program completes (stopping -> stopped), an abort, a fault, or max_steps."""
        self._set_state(RunState.RUNNING, 0.0, "engine", "run started")
        self.timing.watch_gc()
        steps = 0
        t0 = time.perf_counter()
        k = 0
        clocked = paced and getattr(self.driver, "clocked", False)
        previous_start = None
        try:
            while not self.state.terminal and (max_steps is None or steps < max_steps):
                if clocked:
                    self.driver.wait(self.dt_s)
                    now = time.perf_counter()
                    late_s = 0.0 if previous_start is None else max(0.0, now - previous_start - self.dt_s)
                    previous_start = now
                else:
                    late_s = time.perf_counter() - (t0 + k * self.dt_s) if paced else 0.0
                t_s = steps * self.dt_s
                self._step(t_s, late_s)
                if steps >= WARMUP_STEPS:
                    self.timing.record(self._row[E_EXEC], late_s, t_s)
                steps += 1
                if self.timing.overrun_fault and not self.state.terminal and not self.supervisor.tripped:
                    self._overrun_detail = (f"the engine fell behind the clock (the computer is too busy): "
                                            f"{self.timing.missed_cycles} steps of {self.dt_s * 1e3:g} ms missed; "
                                            f"close other programs, then acknowledge and start again")
                if self.state is RunState.STOPPING:
                    self._set_state(RunState.STOPPED, t_s, "engine", "stopped")
                if not paced:
                    continue
                if steps <= WARMUP_STEPS:  # deadlines and periods are timed from the end of the warm-up
                    t0, k, previous_start = time.perf_counter(), 0, None
                elif not clocked:
                    k += 1 + (int(late_s / self.dt_s) if late_s >= self.dt_s else 0)
                    _wait_until(t0 + k * self.dt_s)
            if not self.state.terminal:
                self._set_state(RunState.STOPPING, steps * self.dt_s, "engine", "step limit reached")
                self._set_state(RunState.STOPPED, steps * self.dt_s, "engine", "stopped")
        except Exception as error:  # a fault in the loop itself still ends in the safe state
            if not self.state.terminal:
                self._fault_now(steps * self.dt_s, "engine error", f"{type(error).__name__}: {error}")
            raise
        finally:
            self.timing.unwatch_gc()
            self.driver.safe_state()
        return EngineReport(self.state, steps, steps * self.dt_s, self.timing.summary(), self.supervisor.trip)


def _wait_until(deadline: float) -> None:
    """Sleep until SPIN_S before the deadline, then spin on the clock."""
    remaining = deadline - time.perf_counter()
    if remaining > SPIN_S:
        time.sleep(remaining - SPIN_S)
    while time.perf_counter() < deadline:
        pass
