"""The engine in a process of its own: the 0.5 ms loop keeps its deadlines next to a busy web server.

Why a process: in one process the loop shares the GIL with the API. Measured with
`benchmarks/loop_timing.py`: a paced loop beside a thread doing JSON work missed most deadlines at
CPython's default 5 ms switch interval, and still about 1 % at 0.1 ms; in its own process the same
load leaves it alone. So the parent (web server, recorder, database writer) and the engine process
share only:

- the telemetry ring buffer, in shared memory (the engine writes, the parent reads, nobody blocks);
- a command queue parent -> engine, polled by the loop itself every few steps (`CommandInbox`);
- an E-stop flag in shared memory, read by the loop at the start of every step (never queued), with who
  pressed it and the press's command id beside it;
- an event queue engine -> parent of typed run documents (app/engine/execution/documents.py: state changes, parameter
  changes and refusals, faults, the final report).

The inbox also watches the parent: if the parent process disappears, the run is aborted and the rig driven
to its safe state. There is no relay thread: one at normal priority, holding the GIL while the scheduler
preempted it, stalled the real-time loop for whole scheduler ticks (issue 15: single 11-16 ms stalls faulted
paced runs under 100 light requests per second).
"""

import gc
import os
import queue
from dataclasses import dataclass, field

import numpy as np

from app.engine import frames as F
from app.engine.execution.documents import EngineError, Report
from app.engine.execution.kernels import compile_lock
from app.engine.execution.loop import Command, Engine
from app.engine.execution.program import ProtocolProgram
from app.engine.limits import ENGINE_STEP_S
from app.engine.protocols.protocol import parse_protocol
from app.engine.execution.safety import SafetyLimits, SafetySupervisor
from app.engine.execution.telemetry import TelemetryBuffer
from app.engine.execution.timing import OverrunPolicy

REALTIME_PRIORITY = 50
"""SCHED_FIFO priority the engine process asks for (1-99); where the OS refuses, it runs at normal priority."""

@dataclass(frozen=True)
class RunSpec:
    """Everything the engine process needs to run (picklable)."""

    run_id: str
    protocol_text: str
    protocol_source: str
    design: str
    controller: str
    seed: int
    driver: str
    paced: bool
    telemetry_name: str
    safety: SafetyLimits = field(default_factory=SafetyLimits)
    policy: OverrunPolicy = field(default_factory=OverrunPolicy)
    faults: tuple = ()
    """Sensor faults the sim driver injects (sim.parse_fault texts such as 'p_lv_Pa:nan@2.0'), for tests and drills."""


class _EstopFlag:
    """Adapts a shared multiprocessing.Value to the engine's per-step E-stop check; `source` is who pressed it,
    `command_id` that press's id (shared arrays the manager writes before it sets the flag)."""

    def __init__(self, shared, who, command_id) -> None:
        self._shared, self._who, self._command_id = shared, who, command_id
        self.view = np.frombuffer(shared, dtype=np.int8)
        """The shared byte itself as an int8[1] array: a paced block on the simulated rig reads it every period."""

    def __bool__(self) -> bool:
        return bool(self._shared.value)

    @property
    def source(self) -> str:
        return estop_source(self._who)

    @property
    def command_id(self) -> str | None:
        return self._command_id.value.decode("ascii", "replace") or None


def estop_source(who) -> str:
    """Who pressed the E-stop, from the shared UTF-8 array the manager writes ("an operator" before anyone did)."""
    return who.value.decode("utf-8", "replace") or "an operator"


REALTIME_CPU_ENV = "HMCL_REALTIME_CPU"
"""Environment variable naming the real-time CPU: `hmcl serve` sets it for the engine processes it spawns (it keeps
off that CPU itself, so their inherited CPU set lacks it); an operator may set it for the server and the emulator."""


def realtime_cpu() -> int | None:
    """The CPU a real-time link is pinned to: HMCL_REALTIME_CPU where set, else the highest-numbered one this process
    may use (None where the OS has no CPU affinity). The engine with a clocked driver and `hmcl emulator --realtime`
    choose the same one. ValueError if HMCL_REALTIME_CPU is not a CPU number."""
    try:
        allowed = os.sched_getaffinity(0)
    except AttributeError:
        return None
    reserved = os.environ.get(REALTIME_CPU_ENV)
    if reserved is None:
        return max(allowed)
    if not reserved.isdigit() or int(reserved) >= (os.cpu_count() or 1):
        raise ValueError(f"{REALTIME_CPU_ENV}={reserved!r} is not a CPU of this machine "
                         f"(allowed: 0-{(os.cpu_count() or 1) - 1})")
    return int(reserved)


def keep_off_realtime_cpu(hardware_link: bool) -> str:
    """Keep this process off realtime_cpu() where it has another CPU: every thread it has now and (inherited) every
    thread and process it starts later; record that CPU in HMCL_REALTIME_CPU for the engine processes it spawns
    (engine_main takes it back). Returns what it did, for the start-up line.

    Only for a server that may drive a hardware link (hardware_link: a driver other than `sim` is allowed) or whose
    operator named the CPU (HMCL_REALTIME_CPU): an engine on the simulated rig is not pinned (a late period there is
    a warning, issue 12), so keeping a CPU from the API and the studies (their numba threads, their worker pool)
    would halve them on a 2-core machine and buy nothing.

    Why: the kernel of the test VM does not preempt kernel code (PREEMPT_NONE), so a normal-priority thread inside a
    system call (a SQLite write, a socket send, a page fault) on the engine's CPU holds off the SCHED_FIFO engine and
    target woken meanwhile, for up to milliseconds (measured with ftrace's sched_switch and sched_waking events:
    issue 15, benchmarks/api_load.py)."""
    try:
        allowed = os.sched_getaffinity(0)
    except AttributeError:
        return "CPU affinity not supported: the server shares the engine's CPU"
    if not hardware_link and REALTIME_CPU_ENV not in os.environ:
        return "simulated rig only: the server and its studies use every CPU"
    cpu = realtime_cpu()
    others = allowed - {cpu}
    if not others:
        return f"one CPU: the server shares CPU {cpu} with the engine"
    os.environ[REALTIME_CPU_ENV] = str(cpu)
    for thread in os.listdir("/proc/self/task"):
        os.sched_setaffinity(int(thread), others)
    return f"CPU {cpu} kept for the engine; the server on CPU {', '.join(map(str, sorted(others)))}"


def request_realtime_priority(priority: int = REALTIME_PRIORITY, pin: bool = False) -> str:
    """Ask for real-time (SCHED_FIFO) scheduling of the calling thread at priority (1-99) so other processes cannot
    delay a step, and once granted, with pin, pin it to realtime_cpu(); report what we got ('SCHED_FIFO 50 on CPU 1').

    The loop sleeps most of each period, so it leaves the rest of the machine its time. Pinning is for the
    two ends of a UDP link on one host (the engine and an emulated target): on one CPU, a stall of that CPU
    (a hypervisor taking the virtual CPU away for 1-2 ms, about once a second per CPU on the 2-core test VM)
    stops both at once; on two, it silences the target for the engine's 3-period watchdog. A thread is not
    pinned without the priority: at normal priority it must be free to move away from a busy CPU.
    """
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, PermissionError, OSError):
        return "normal (real-time scheduling refused)"
    cpu = realtime_cpu() if pin else None
    if cpu is None:
        return f"SCHED_FIFO {priority}"
    os.sched_setaffinity(0, {cpu})
    return f"SCHED_FIFO {priority} on CPU {cpu}"


def regain_realtime_cpu() -> None:
    """In a process spawned by one that keeps off the real-time CPU (HMCL_REALTIME_CPU set): add that CPU back to
    the ones this thread may run on (an engine process, which pins itself there once it is real-time)."""
    if REALTIME_CPU_ENV in os.environ:
        os.sched_setaffinity(0, os.sched_getaffinity(0) | {realtime_cpu()})


def leave_realtime_priority() -> None:
    """Back to normal scheduling once the real-time part is over: a process's teardown at SCHED_FIFO on the
    real-time CPU held it for ~20 ms (issue 15, the emulator's exit)."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, PermissionError, OSError):
        pass


class CommandInbox:
    """The parent's command queue as the engine loop polls it (Engine's `inbox`): never waits; an abort once the
    parent process is gone (or its end of the queue broke)."""

    def __init__(self, commands, parent_pid: int) -> None:
        self._commands, self._parent_pid = commands, parent_pid

    def __call__(self) -> list[Command]:
        if os.getppid() != self._parent_pid:
            return [Command("abort", "engine: parent process gone")]
        arrived = []
        while True:
            try:
                arrived.append(self._commands.get_nowait())
            except queue.Empty:
                return arrived
            except (OSError, EOFError, ValueError):  # the pipe closed: the parent died
                return arrived + [Command("abort", "engine: parent process gone")]


def _make_driver(spec: RunSpec, program: ProtocolProgram):
    """The run's driver, not yet open; the simulated rig starts where the program's set-up assumes it is."""
    from app.drivers.base import open_driver
    from app.drivers.sim import parse_fault

    if spec.driver != "sim":
        return open_driver(spec.driver)
    driver = open_driver("sim", design=spec.design, seed=spec.seed, realism=program.realism,
                         faults=tuple(parse_fault(text) for text in spec.faults))
    driver.plant[:] = program.initial_plant_state()
    return driver


def engine_main(spec: RunSpec, commands, events, estop_flag, estop_who, estop_id, parent_pid: int) -> None:
    """Entry point of the engine process: build the run, run it, report how it ended (run documents on `events`)."""
    emit = events.put_nowait

    with compile_lock():  # the pre-flight worker compiling the kernels on a fresh cache: wait, then load them
        try:
            regain_realtime_cpu()
            protocol = parse_protocol(spec.protocol_text, spec.protocol_source)
            program = ProtocolProgram(protocol, spec.design, spec.controller, spec.seed, ENGINE_STEP_S)
            driver = _make_driver(spec, program)
            telemetry = TelemetryBuffer.attach(spec.telemetry_name)
        except Exception as error:
            emit(EngineError(source="engine", message=f"{type(error).__name__}: {error}", phase="setup"))
            return
        supervisor = SafetySupervisor(spec.safety, required_signals=(F.S_P_LV, F.S_P_AO, F.S_H_LV, F.S_H_AO,
                                                                      F.S_Q_PUMP))
        engine = Engine(driver, program, supervisor, telemetry, ENGINE_STEP_S, spec.policy, emit,
                        estop_flag=_EstopFlag(estop_flag, estop_who, estop_id),
                        inbox=CommandInbox(commands, parent_pid))
        engine.warm_up()
        supervisor.warm_up()
        telemetry.warm_up()
    gc.collect()
    gc.freeze()  # everything built so far is permanent: later collections skip it
    scheduling = request_realtime_priority(pin=driver.clocked) if spec.paced else "normal (unpaced)"
    try:  # the link goes live only now, so a target does not wait out the set-up in its watchdog's safe state
        driver.open()
    except Exception as error:
        telemetry.close()
        emit(EngineError(source="engine", message=f"{type(error).__name__}: {error}", phase="setup"))
        return
    try:
        report = engine.run(paced=spec.paced)
        emit(Report(source="engine", state=report.state.value, steps=report.steps, t_s=report.t_s,
                    timing=report.timing, link=driver.stats(), scheduling=scheduling,
                    trip=None if report.trip is None else {"t_s": report.trip.t_s, "cause": report.trip.cause,
                                                           "signal": report.trip.signal,
                                                           "detail": report.trip.detail}))
    except Exception as error:
        emit(EngineError(source="engine", message=f"{type(error).__name__}: {error}", phase="run"))
    finally:
        driver.close()
        leave_realtime_priority()
        telemetry.close()
