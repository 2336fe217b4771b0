"""The engine loop with a scripted driver and the real step program: state machine, E-stop, faults, overruns,
telemetry. The driver stands for hardware (it is not the simulated rig), so the overrun policy faults."""

import math
import time

import numpy as np

from app.drivers.sim import SimDriver
from app.engine import frames as F
from app.engine.execution.loop import INBOX_POLL_STEPS, WARMUP_STEPS, Command, Engine
from app.engine.execution.program import PROGRAM_SIGNALS, P_HR, ProtocolProgram
from app.engine.execution.run_state import RunState
from app.engine.execution.safety import SafetySupervisor
from app.engine.execution.step import ACTUATOR_COLUMN0, E_TRIPPED, PROGRAM_COLUMN0, telemetry_signals
from app.engine.execution.telemetry import TelemetryBuffer
from app.engine.execution.timing import OverrunPolicy
from app.engine.protocols.protocol import parse_protocol
from app.units import gauge_mmhg_to_abs_pa, lmin_to_m3s, mm_to_m

DT_S = 0.5e-3
PROTOCOL = """name: engine-loop
rig: sota
controller: {{kind: mimo}}
segments:
  - {{name: steady, duration_s: {duration_s}, condition: partial, hr_bpm: 91}}
"""


def protocol_program(duration_s: float = 0.05) -> ProtocolProgram:
    """The step program of a short steady partial-support protocol (duration_s of 0.5 ms steps)."""
    return ProtocolProgram(parse_protocol(PROTOCOL.format(duration_s=duration_s), "test"))


class ScriptedDriver:
    """Plausible sensor frames; `nan_at` puts a NaN into p_lv at that step, `invalid_at` (steps) marks p_lv invalid
    (a dropout: NaN with its validity bit cleared), `slow_at` sleeps slow_s in that step's read; records every
    command."""

    def __init__(self, nan_at=None, silent_from=None, invalid_at=(), slow_at=(), slow_s=0.0, on_read=None):
        self.k = 0
        self.nan_at, self.silent_from, self.invalid_at = nan_at, silent_from, invalid_at
        self.slow_at, self.slow_s, self.on_read = slow_at, slow_s, on_read
        self.commands = []
        self.safe_calls = 0

    def read(self):
        k = self.k
        self.k += 1
        if self.on_read is not None:
            self.on_read(k)
        if k in self.slow_at:
            time.sleep(self.slow_s)
        if self.silent_from is not None and k >= self.silent_from:
            return None, 0
        frame = np.zeros(F.N_SENSORS)
        wiggle = 0.1 * math.sin(k)
        frame[F.S_T] = k * DT_S
        frame[F.S_P_LV] = gauge_mmhg_to_abs_pa(10.0 + wiggle)
        frame[F.S_P_AO] = gauge_mmhg_to_abs_pa(80.0 + wiggle)
        frame[F.S_H_LV] = mm_to_m(35.0 + wiggle)
        frame[F.S_H_AO] = mm_to_m(35.0 - wiggle)
        frame[F.S_Q_PUMP] = lmin_to_m3s(2.3 + wiggle)
        if k == self.nan_at:
            frame[F.S_P_LV] = math.nan
        if k in self.invalid_at:
            frame[F.S_P_LV] = math.nan
            return frame, F.ALL_VALID & ~(1 << F.S_P_LV)
        return frame, F.ALL_VALID

    def write(self, command):
        self.commands.append(command.copy())

    def safe_state(self):
        self.safe_calls += 1


def make_engine(driver, program, policy=OverrunPolicy(), inbox=None):
    events = []
    buffer = TelemetryBuffer(telemetry_signals(PROGRAM_SIGNALS), capacity=8192)
    engine = Engine(driver, program, SafetySupervisor(), buffer, DT_S, policy,
                    emit=lambda kind, **fields: events.append((kind, fields)), inbox=inbox)
    return engine, buffer, events


def test_program_completion_stops_the_run_and_telemetry_has_every_step():
    driver, program = ScriptedDriver(), protocol_program(0.05)
    engine, buffer, events = make_engine(driver, program)
    report = engine.run(paced=False)
    assert report.state is RunState.STOPPED and report.steps == program.total_steps == 100
    assert [f["new"] for kind, f in events if kind == "state"] == ["running", "stopping", "stopped"]
    rows = buffer.latest(100)
    np.testing.assert_allclose(rows[:, 0], np.arange(100) * DT_S)
    assert driver.safe_calls == 1
    np.testing.assert_array_equal(rows[:, ACTUATOR_COLUMN0:PROGRAM_COLUMN0], np.array(driver.commands))
    assert np.all(rows[:, PROGRAM_COLUMN0 + P_HR] == 91.0)


def test_nan_sensor_faults_in_that_step_and_the_same_write_is_the_safe_state():
    driver, program = ScriptedDriver(nan_at=40), protocol_program(1.0)
    engine, buffer, events = make_engine(driver, program)
    report = engine.run(paced=False)
    assert report.state is RunState.FAULTED and report.steps == 41
    assert report.trip.signal == "p_lv_Pa"
    assert driver.commands[39][F.A_SAFE] == 0.0 and driver.commands[39][F.A_SAFETY_OPEN] == 1.0
    assert driver.commands[40][F.A_X_PV_LV] == 0.0 and driver.commands[40][F.A_SAFETY_OPEN] == 0.0
    assert driver.commands[40][F.A_SAFE] == 1.0
    assert buffer.latest(1)[0, E_TRIPPED] == 1.0
    assert any(kind == "fault" and "NaN" in f["message"] for kind, f in events)


def test_estop_trips_in_the_next_step():
    program = protocol_program(1.0)
    engine = None

    def press_at_10(k):
        if k == 10:
            engine.estop("viewer bob")

    driver = ScriptedDriver(on_read=press_at_10)
    engine, _, events = make_engine(driver, program)
    report = engine.run(paced=False)
    assert report.state is RunState.FAULTED and report.steps == 12
    assert driver.commands[10][F.A_SAFE] == 0.0 and driver.commands[11][F.A_SAFE] == 1.0
    assert report.trip.cause == "E-stop" and "viewer bob" in report.trip.detail


def test_watchdog_trips_when_frames_stop():
    driver, program = ScriptedDriver(silent_from=20), protocol_program(1.0)
    engine, _, _ = make_engine(driver, program)
    report = engine.run(paced=False)
    assert report.state is RunState.FAULTED and report.steps == 23 and report.trip.cause == "watchdog"


def test_commands_are_applied_at_step_boundaries_and_logged():
    driver, program = ScriptedDriver(), protocol_program(0.05)
    engine, buffer, events = make_engine(driver, program)
    engine.submit(Command("change", "api:alice", "hr_bpm", 120.0))
    engine.submit(Command("change", "api:alice", "hr_bpm", 500.0))
    engine.run(paced=False)
    assert ("parameter", {"t_s": 0.0, "source": "api:alice", "name": "hr_bpm", "old": 91.0, "new": 120.0}) in events
    assert any(kind == "rejected" and "500" in f["message"] for kind, f in events)
    hr = buffer.latest(100)[:, PROGRAM_COLUMN0 + P_HR]
    assert hr[0] == 91.0 < hr[-1] <= 120.0 and np.all(np.diff(hr) >= 0.0)  # ramped at its live rate


def test_another_processs_inbox_is_polled_every_few_steps_by_the_loop_itself():
    driver, program = ScriptedDriver(), protocol_program(1.0)
    polls = []

    def inbox():
        polls.append(driver.k)
        return [Command("stop", "api:alice")] if len(polls) == 3 else []

    engine, _, events = make_engine(driver, program, inbox=inbox)
    report = engine.run(paced=False)
    assert polls == [0, INBOX_POLL_STEPS, 2 * INBOX_POLL_STEPS]  # driver.k: steps read before the poll
    assert report.state is RunState.STOPPED and report.steps == 2 * INBOX_POLL_STEPS + 1
    assert ("stopping", "api:alice") in [(f["new"], f["source"]) for kind, f in events if kind == "state"]


def test_abort_ends_the_run_at_once():
    driver, program = ScriptedDriver(), protocol_program(1.0)
    engine, _, _ = make_engine(driver, program)
    engine.submit(Command("abort", "api:alice"))
    report = engine.run(paced=False)
    assert report.state is RunState.ABORTED and report.steps == 1 and driver.safe_calls == 1


def test_paced_run_keeps_its_period_and_counts_an_injected_slow_step():
    driver, program = ScriptedDriver(slow_at=(200,), slow_s=0.0026), protocol_program(0.2)
    engine, _, _ = make_engine(driver, program, OverrunPolicy(max_missed_cycles=10**6))  # load must not fault it
    start = time.perf_counter()
    report = engine.run(paced=True)
    elapsed = time.perf_counter() - start
    assert report.state is RunState.STOPPED
    assert report.timing["missed_deadlines"] >= 1
    # 2.6 ms of sleeping past a 0.5 ms deadline loses at least 4 whole periods, and the loop re-aligns
    assert report.timing["missed_cycles"] >= 4
    assert elapsed >= (400 - WARMUP_STEPS - 1) * DT_S  # paced once the warm-up steps are done


def test_overrun_policy_faults_a_run_on_hardware():
    driver = ScriptedDriver(slow_at=tuple(range(100, 110)), slow_s=0.0012)
    engine, _, events = make_engine(driver, protocol_program(1.0), OverrunPolicy(max_missed_cycles=5,
                                                                                 window_steps=2000))
    report = engine.run(paced=True)
    assert report.state is RunState.FAULTED and report.timing["overrun_fault"]
    assert any(kind == "state" and "overrun" in f["message"] for kind, f in events)
    assert driver.commands[-1][F.A_SAFE] == 1.0


def test_overrun_policy_warns_and_goes_on_with_the_simulated_rig():
    """Nothing physical is at stake when the host falls behind a simulated rig: one warning event with the
    figure, and the run completes."""
    program = protocol_program(0.3)
    driver = SimDriver(design="sota", seed=0, realism=program.realism)
    driver.plant[:] = program.initial_plant_state()
    original_prepare = program.prepare

    def slow_prepare(t_s, last_q_pump_m3_s):  # the Python side before each block from step 100 to 300 takes 1.2 ms
        if 100 <= driver.k < 300:
            time.sleep(0.0012)
        original_prepare(t_s, last_q_pump_m3_s)

    program.prepare = slow_prepare
    engine, _, events = make_engine(driver, program, OverrunPolicy(max_missed_cycles=5, window_steps=2000))
    report = engine.run(paced=True)
    assert report.state is RunState.STOPPED and report.timing["overrun_fault"]
    warnings = [f for kind, f in events if kind == "warning"]
    assert len(warnings) == 1 and "steps of 0.5 ms missed" in warnings[0]["message"]


def test_non_finite_command_faults_the_run_and_that_steps_write_is_the_safe_state():
    """A program gone wrong (its heart rate NaN from step 30 on, so every reference and command is NaN): the
    supervisor's guard trips in that step and sends the safe state instead."""
    program = protocol_program(1.0)

    def break_at_30(k):
        if k == 30:
            program.setpoints = program.setpoints[:6] + (math.nan,) + program.setpoints[7:]

    driver = ScriptedDriver(on_read=break_at_30)
    engine, buffer, events = make_engine(driver, program)
    report = engine.run(paced=False)
    assert report.state is RunState.FAULTED and report.steps == 31 and report.trip.cause == "controller fault"
    assert driver.commands[29][F.A_SAFE] == 0.0 and driver.commands[30][F.A_SAFE] == 1.0
    assert buffer.latest(1)[0, E_TRIPPED] == 1.0
    assert [f["new"] for kind, f in events if kind == "state"][-1] == "faulted"
    assert any(kind == "fault" and "non-finite command for" in f["message"] for kind, f in events)


def test_a_signal_invalid_for_fewer_periods_than_the_watchdog_holds_the_last_command():
    driver, program = ScriptedDriver(invalid_at=(40, 41)), protocol_program(0.05)
    engine, _, _ = make_engine(driver, program)
    report = engine.run(paced=False)
    assert report.state is RunState.STOPPED and report.steps == 100
    np.testing.assert_array_equal(driver.commands[40], driver.commands[39])
    np.testing.assert_array_equal(driver.commands[41], driver.commands[39])
    assert not np.array_equal(driver.commands[42], driver.commands[39])


def test_an_acknowledge_without_a_latched_trip_resets_nothing():
    program = protocol_program(1.0)
    engine = None

    def acknowledge(k):
        engine.submit(Command("ack", "operator eve"))  # applied before the next step's read

    driver = ScriptedDriver(silent_from=20, on_read=acknowledge)
    engine, _, events = make_engine(driver, program)
    report = engine.run(paced=False)
    assert report.state is RunState.FAULTED and report.steps == 23 and report.trip.cause == "watchdog"
    assert sum(1 for kind, f in events if kind == "operator" and f["message"] == "nothing to acknowledge") >= 20


def test_an_overrun_fault_is_the_next_steps_only_write_and_is_recorded():
    driver = ScriptedDriver(slow_at=tuple(range(100, 110)), slow_s=0.0012)
    engine, buffer, events = make_engine(driver, protocol_program(1.0), OverrunPolicy(max_missed_cycles=5,
                                                                                      window_steps=2000))
    report = engine.run(paced=True)
    assert report.state is RunState.FAULTED and report.trip.cause == "overrun policy"
    assert len(driver.commands) == report.steps  # one actuator frame per period, the safe one included
    last = buffer.latest(1)[0]
    assert last[E_TRIPPED] == 1.0 and last[ACTUATOR_COLUMN0 + F.A_SAFE] == 1.0
    assert "fell behind the clock" in report.trip.detail
