"""Paced runs on the simulated rig: blocks of periods paced inside the compiled step (execution/pacing.py).

Known answers: the clock is CLOCK_MONOTONIC (Python's time.monotonic_ns); a paced run keeps real time; every
row of a paced block carries its own lateness and execution time; the shared E-stop byte is read by the
compiled block itself, every period; the paced rows equal the unpaced ones (the same step, the same seed).
"""

import threading
import time

import numpy as np

from app.drivers.sim import SimDriver
from app.engine.execution.loop import WARMUP_STEPS, Engine
from app.engine.execution.pacing import PACED_BLOCK_STEPS, monotonic_ns
from app.engine.execution.program import ProtocolProgram
from app.engine.execution.run_state import RunState
from app.engine.execution.safety import SafetySupervisor
from app.engine.execution.step import ACTUATOR_COLUMN0, E_EXEC, E_LATE, E_TRIPPED, telemetry_signals
from app.engine.execution.telemetry import HOLD_RECORDING, TelemetryBuffer
from app.engine.execution.timing import OverrunPolicy
from app.engine import frames as F
from app.engine.protocols.protocol import parse_protocol
from numba import njit

DT_S = 0.5e-3
PROTOCOL = """name: pacing
rig: atraumatic
controller: {{kind: mimo}}
segments:
  - {{name: steady, duration_s: {duration_s}, condition: partial, hr_bpm: 91}}
"""


class SharedByte:
    """An E-stop flag as the engine process has it: a byte another process sets (`view`), and who set it. Its
    truth value is False, as if the Python side between blocks never looked: only the compiled block reads it."""

    source = "operator zoe"

    def __init__(self) -> None:
        self.view = np.zeros(1, dtype=np.int8)

    def __bool__(self) -> bool:
        return False


def _engine(duration_s: float, estop_flag=None):
    program = ProtocolProgram(parse_protocol(PROTOCOL.format(duration_s=duration_s), "test"))
    driver = SimDriver(design=program.design, seed=program.seed, realism=program.realism)
    driver.plant[:] = program.initial_plant_state()
    ring = TelemetryBuffer(telemetry_signals(program.signals), capacity=int(duration_s / DT_S) + 10)
    engine = Engine(driver, program, SafetySupervisor(), ring, DT_S, OverrunPolicy(max_missed_cycles=10**6),
                    estop_flag=estop_flag)
    return engine, ring, program


@njit(cache=True)
def _compiled_now():
    return monotonic_ns()


def test_the_compiled_clock_is_pythons_monotonic_clock():
    before = time.monotonic_ns()
    now = _compiled_now()
    after = time.monotonic_ns()
    assert before <= now <= after


def test_a_paced_run_keeps_real_time_and_stamps_every_row_with_its_timing():
    engine, ring, program = _engine(0.5)
    started = time.perf_counter()
    report = engine.run(paced=True)
    elapsed = time.perf_counter() - started
    assert report.state is RunState.STOPPED and report.steps == program.total_steps == 1000
    assert elapsed >= (1000 - WARMUP_STEPS - 1) * DT_S  # paced once the warm-up steps are done
    rows = ring.latest(1000)
    paced = rows[WARMUP_STEPS:]
    assert np.all(rows[:WARMUP_STEPS, E_EXEC] == 0.0)  # the warm-up runs unpaced and untimed
    assert np.all(paced[:, E_EXEC] > 0.0) and np.all(paced[:, E_EXEC] < 0.5)
    assert np.all(paced[:, E_LATE] >= 0.0)
    timing = report.timing
    assert timing["steps"] == 1000 - WARMUP_STEPS
    assert timing["between_blocks"]["min_us"] > 0.0  # Python's time between blocks, reported on its own
    blocks = (1000 - WARMUP_STEPS) / PACED_BLOCK_STEPS
    assert timing["steps"] / PACED_BLOCK_STEPS <= blocks + 1


def test_paced_rows_equal_unpaced_rows_but_for_their_timing_columns():
    paced_engine, paced_ring, _ = _engine(0.2)
    paced_engine.run(paced=True)
    fast_engine, fast_ring, _ = _engine(0.2)
    fast_engine.run(paced=False)
    paced, fast = paced_ring.latest(400), fast_ring.latest(400)
    timing = [E_EXEC, E_LATE]
    np.testing.assert_array_equal(np.delete(paced, timing, axis=1), np.delete(fast, timing, axis=1))


def test_the_block_reads_the_shared_estop_byte_before_every_period():
    """Set before the run, only the compiled block can see it (the flag's truth value says no): the first period
    trips, its one actuator frame is the safe state, and the trip names who pressed it."""
    flag = SharedByte()
    flag.view[0] = 1
    engine, ring, _ = _engine(0.5, flag)
    report = engine.run(paced=True)
    assert report.state is RunState.FAULTED and report.steps == 1
    assert report.trip.cause == "E-stop" and "operator zoe" in report.trip.detail
    row = ring.latest(1)[0]
    assert row[E_TRIPPED] == 1.0 and row[ACTUATOR_COLUMN0 + F.A_SAFE] == 1.0


def test_an_estop_pressed_during_a_block_trips_within_a_period_of_the_byte_being_set():
    flag = SharedByte()
    engine, ring, _ = _engine(2.0, flag)
    pressed_ns = []

    def press():
        time.sleep(0.2)
        pressed_ns.append(time.monotonic_ns())
        flag.view[0] = 1

    presser = threading.Thread(target=press)
    presser.start()  # the block holds the GIL while it runs, so the press lands between two of its periods
    started_ns = time.monotonic_ns()
    report = engine.run(paced=True)
    presser.join()
    assert report.state is RunState.FAULTED and report.trip.cause == "E-stop"
    assert report.steps < 2.0 / DT_S
    # the trip's run time against the press's wall time since the start: within one block (the GIL hand-over)
    # plus one period, with the warm-up's unpaced steps counted
    pressed_s = (pressed_ns[0] - started_ns) * 1e-9
    assert report.trip.t_s <= pressed_s + (PACED_BLOCK_STEPS + 1) * DT_S + WARMUP_STEPS * DT_S


def test_an_unpaced_run_waits_for_a_slow_reader_that_holds_instead_of_lapping_it():
    """An unpaced run computes far faster than a recorder writes: with the reader's hold, every row of a 2 s run
    reaches a reader that takes at most 300 rows every 5 ms through a ring of 500 rows."""
    program = ProtocolProgram(parse_protocol(PROTOCOL.format(duration_s=2.0), "test"))
    driver = SimDriver(design=program.design, seed=program.seed, realism=program.realism)
    driver.plant[:] = program.initial_plant_state()
    ring = TelemetryBuffer(telemetry_signals(program.signals), capacity=500)
    ring.hold(HOLD_RECORDING, 0)
    engine = Engine(driver, program, SafetySupervisor(), ring, DT_S)
    seen, missed, done = [], [], threading.Event()

    def read_slowly():
        seq = 0
        while not (done.is_set() and seq == ring.count):
            rows, seq, lost = ring.read_since(seq, max_rows=300)
            ring.hold(HOLD_RECORDING, seq)
            seen.append(rows[:, 0])
            missed.append(lost)
            time.sleep(0.005)

    reader = threading.Thread(target=read_slowly)
    reader.start()
    report = engine.run(paced=False)
    done.set()
    reader.join(30)
    times = np.concatenate(seen)
    assert report.state is RunState.STOPPED and sum(missed) == 0
    np.testing.assert_allclose(times, np.arange(program.total_steps) * DT_S, rtol=0, atol=1e-12)
