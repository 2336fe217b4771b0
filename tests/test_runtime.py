"""The engine in its own process behind the run manager: lifecycle, faults, E-stop, crash, recording kept."""

import errno
import os
import signal
import threading
import time

import numpy as np
import pytest

from app.engine.execution.run_state import RunState
from app.engine.execution.safety import SafetyLimits
from api_support import TOLERANT, wait_until_gone
from app.runtime.fault_latch import FaultLatch
from app.runtime.manager import FaultLatched, RunActive, RunManager
from app.store.recording import Recorder, open_recording

PROTOCOL = """
name: runtime-test
description: partial support, 91 bpm, short
rig: {rig}
controller: {{kind: mimo}}
realism: {{profile: default, seed: 3}}
segments:
  - name: steady
    duration_s: {seconds}
    condition: partial
    hr_bpm: 91
    analysis: {{start_s: 1, end_s: {seconds}}}
"""


def protocol(seconds=3, rig="atraumatic"):
    return PROTOCOL.format(seconds=seconds, rig=rig)


def recorded(manager, run_id, *signals):
    recording = open_recording(manager.recording_dir(run_id))
    return np.concatenate(list(recording.iter_chunks(list(signals))))


def wait_for_state(manager, states, timeout_s=60.0):
    deadline = time.monotonic() + timeout_s
    while manager.reader().status()["state"] not in states:
        assert time.monotonic() < deadline, f"run never reached {states}: {manager.reader().status()}"
        time.sleep(0.02)


def test_unpaced_run_completes_with_its_record_events_recording_and_metrics(manager):
    run_id = manager.start(protocol(3), source="test.yaml", paced=False, operator="alice")
    assert manager.wait(run_id, 120)
    record = manager.store.run(run_id)
    assert record.state is RunState.STOPPED and record.operator == "alice"
    assert record.settings["controller"] == "mimo" and record.rig_design == "atraumatic"
    states = [e.new for e in manager.store.events(run_id, kind="state")]
    assert states == ["running", "stopping", "stopped"]
    t = recorded(manager, run_id, "t_s")[:, 0]
    assert len(t) == 6000 and np.allclose(np.diff(t), 0.5e-3)
    windows = manager.reader(run_id).metrics()
    assert [w["name"] for w in windows] == ["steady"]
    assert windows[0]["metrics"]["p_lv"]["e_star_rmse_mmHg"] < 10.0
    live = [e.document.window for e in manager.store.events(run_id, kind="metrics")]
    assert live[0]["metrics"]["p_lv"]["e_rmse_mmHg"] == pytest.approx(windows[0]["metrics"]["p_lv"]["e_rmse_mmHg"])
    assert manager.reader().status()["latest_beat"]["metrics"]["q_pump"]["mean_L_min"] > 1.0
    beats = manager.reader(run_id).beats()
    assert len(beats) == int(3.0 * 91 / 60) - 1  # complete beats after the first beat start (91 bpm, 3 s)
    assert [b["beat"] for b in beats] == list(range(1, len(beats) + 1))
    assert all(0.62 < b["metrics"]["duration_s"] < 0.7 for b in beats)  # 60/91 s each


def test_second_start_while_active_is_refused(manager):
    run_id = manager.start(protocol(20), paced=True)
    with pytest.raises(RunActive):
        manager.start(protocol(3), paced=False)
    manager.abort("test")
    assert manager.wait(run_id, 60)
    assert manager.store.run(run_id).state is RunState.ABORTED


def test_nan_pressure_trips_in_one_step_keeps_the_data_and_latches(manager):
    run_id = manager.start(protocol(4), paced=False, faults=("p_lv_Pa:nan@2.0",))
    assert manager.wait(run_id, 120)
    record = manager.store.run(run_id)
    assert record.state is RunState.FAULTED and "NaN" in record.fault_cause
    rows = recorded(manager, run_id, "t_s", "tripped", "command_safe_state", "command_x_pv_lv",
                    "command_safety_valves_open")
    first_trip = np.flatnonzero(rows[:, 1] == 1.0)[0]
    assert rows[first_trip, 0] == pytest.approx(2.0 + 0.5e-3, abs=1.1e-3)  # the fault, one step of sensor delay
    assert rows[first_trip, 2] == 1.0 and rows[first_trip, 3] == 0.0 and rows[first_trip, 4] == 0.0
    assert rows[:first_trip, 2].max() == 0.0 and first_trip > 3900  # data up to the fault is on disk
    with pytest.raises(FaultLatched):
        manager.start(protocol(3), paced=False)
    assert "NaN" in manager.acknowledge("operator bob")["cause"]
    next_id = manager.start(protocol(2), paced=False)
    assert manager.wait(next_id, 120) and manager.store.run(next_id).state is RunState.STOPPED


def test_level_beyond_its_trip_limit_faults(tmp_path):
    manager = RunManager(tmp_path, safety=SafetyLimits(level_trip_mm=(30.0, 36.5)), policy=TOLERANT)
    try:
        run_id = manager.start(protocol(4, rig="sota"), paced=False, faults=("h_ao_m:offset@2.0:0.0019",))
        assert manager.wait(run_id, 120)
        record = manager.store.run(run_id)
        assert record.state is RunState.FAULTED and "trip limit" in record.fault_cause and "h_ao_m" in record.fault_cause
    finally:
        manager.close()


def test_estop_during_a_paced_run_reaches_the_safe_state_in_the_next_step(manager):
    run_id = manager.start(protocol(30), paced=True)
    wait_for_state(manager, {"running"})
    time.sleep(0.5)
    manager.estop("viewer carol")
    assert manager.wait(run_id, 60)
    record = manager.store.run(run_id)
    assert record.state is RunState.FAULTED and record.fault_cause == "E-stop: pressed by viewer carol"
    rows = recorded(manager, run_id, "tripped", "command_safe_state", "command_x_pv_ao")
    first_trip = np.flatnonzero(rows[:, 0] == 1.0)[0]
    assert rows[first_trip, 1] == 1.0 and rows[first_trip, 2] == 0.0
    estops = manager.store.events(run_id, kind="estop")
    assert any("carol" in e.source for e in estops)
    fault = manager.store.events(run_id, kind="fault")[0]
    assert fault.command_id == estops[0].command_id and len(fault.command_id) == 32  # the press's id, echoed


def test_engine_killed_mid_run_faults_latches_its_cause_and_keeps_its_data_to_within_a_second(manager):
    run_id = manager.start(protocol(60), paced=True)
    wait_for_state(manager, {"running"})
    time.sleep(2.5)
    t_killed = manager.reader().status()["t_s"]
    os.kill(manager.reader().engine_pid, signal.SIGKILL)
    assert manager.wait(run_id, 60)
    record = manager.store.run(run_id)
    ended = manager.store.events(run_id, kind="state")[-1]
    cause = "the engine process ended with exit code -9 (killed by SIGKILL) during the run"
    assert record.state is RunState.FAULTED and record.fault_cause == cause == ended.message
    assert manager.latched_fault["cause"] == cause  # issue 15 item 11: the next run waits for an acknowledge
    with pytest.raises(FaultLatched, match="killed by SIGKILL"):
        manager.start(protocol(2), paced=False)
    t = recorded(manager, run_id, "t_s")[:, 0]
    assert t[-1] >= t_killed - 1.0
    assert ended.t_s == pytest.approx(t[-1], abs=0.5)  # the log says how far the run got (its length on the page)


HOST_SCRIPT = """
import sys, time
from app.engine.execution.timing import OverrunPolicy
from app.runtime.manager import RunManager
if __name__ == "__main__":
    manager = RunManager(sys.argv[1], policy=OverrunPolicy(max_missed_cycles=10**6))
    run_id = manager.start(open(sys.argv[2]).read(), paced=True)
    while manager.reader().status()["t_s"] < 2.0:
        time.sleep(0.02)
    print(run_id, manager.reader().engine_pid, manager.reader().status()["t_s"], flush=True)
    time.sleep(60)
"""


def test_host_killed_mid_run_leaves_an_aborted_run_its_data_and_no_engine_behind(tmp_path):
    import subprocess
    import sys

    script, protocol_file = tmp_path / "host.py", tmp_path / "p.yaml"
    script.write_text(HOST_SCRIPT)
    protocol_file.write_text(protocol(60))
    host = subprocess.Popen([sys.executable, str(script), str(tmp_path / "data"), str(protocol_file)],
                            stdout=subprocess.PIPE, text=True)
    run_id, engine_pid, t_seen = host.stdout.readline().split()
    time.sleep(0.5)
    host.kill()
    host.wait()
    wait_until_gone(engine_pid, "the engine")
    restarted = RunManager(tmp_path / "data")
    try:
        assert restarted.store.run(run_id).state is RunState.ABORTED
        t = np.concatenate(list(open_recording(restarted.recording_dir(run_id)).iter_chunks(["t_s"])))[:, 0]
        assert t[-1] >= float(t_seen) + 0.5 - 1.0
        extent = restarted.store.events(run_id, kind="recording")[-1]
        assert extent.t_s == t[-1] and "read on recovery" in extent.message  # the run's length for the Runs page
    finally:
        restarted.close()


def test_estop_between_runs_blocks_the_next_start_until_acknowledged(manager):
    manager.estop("viewer dan")
    with pytest.raises(FaultLatched, match="E-stop pressed by viewer dan while no run was active"):
        manager.start(protocol(2), paced=False)
    manager.acknowledge("operator erin")
    run_id = manager.start(protocol(2), paced=False)
    assert manager.wait(run_id, 120) and manager.store.run(run_id).state is RunState.STOPPED


def test_estop_between_runs_answers_while_the_disk_is_stalled_and_the_latch_file_follows(manager, monkeypatch):
    """The E-stop review: an E-stop between runs fsynced the latch file in the caller's thread, the API's event loop
    (100 ms and more while exports read the disk, benchmarks/estop_load.py)."""
    disk = threading.Event()
    fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (disk.wait(30), fsync(fd)))
    press = threading.Thread(target=manager.estop, args=("viewer gil",))
    press.start()
    press.join(10)
    stalled = press.is_alive()
    disk.set()
    press.join()
    assert not stalled, "the E-stop waited for the disk"
    assert "viewer gil" in manager.latched_fault["cause"]
    latch = FaultLatch(manager.data_dir)
    deadline = time.monotonic() + 10
    while latch.load() is None:
        assert time.monotonic() < deadline, "the latch never reached its file"
        time.sleep(0.01)
    manager.acknowledge("operator hal")
    assert latch.load() is None and manager.latched_fault is None


def test_estop_while_a_run_is_being_created_trips_its_first_step(manager, monkeypatch):
    create_run = manager.store.create_run

    def create_run_then_estop(**fields):
        run_id = create_run(**fields)
        manager.estop("viewer fay")  # after start() checked for a latched fault, before the engine exists
        return run_id

    monkeypatch.setattr(manager.store, "create_run", create_run_then_estop)
    run_id = manager.start(protocol(2), paced=False)
    assert manager.wait(run_id, 120)
    record = manager.store.run(run_id)
    assert record.state is RunState.FAULTED and record.fault_cause.startswith("E-stop")
    assert any("viewer fay" in e.message for e in manager.store.events(run_id, kind="estop"))
    t_tripped = recorded(manager, run_id, "t_s", "tripped")
    assert t_tripped[0, 1] == 1.0  # the first step already in the safe state
    with pytest.raises(FaultLatched):
        manager.start(protocol(2), paced=False)


def test_an_acknowledge_during_start_up_cancels_no_estop(manager, monkeypatch):
    """Issue 15 item 8: POST /runs, POST /estop, POST /faults/acknowledge let the run go on."""
    create_run = manager.store.create_run

    acknowledged = []
    acknowledger = threading.Thread(target=lambda: acknowledged.append(manager.acknowledge("operator ivy")))

    def create_run_then_estop_and_acknowledge(**fields):
        run_id = create_run(**fields)
        manager.estop("viewer hal")
        acknowledger.start()  # it waits for start() to finish, then finds nothing latched yet
        return run_id

    monkeypatch.setattr(manager.store, "create_run", create_run_then_estop_and_acknowledge)
    run_id = manager.start(protocol(2), paced=False)
    acknowledger.join(10)
    assert acknowledged == [None]  # nothing was cleared
    assert manager.wait(run_id, 120)
    record = manager.store.run(run_id)
    assert record.state is RunState.FAULTED and record.fault_cause.startswith("E-stop")
    assert manager.latched_fault is not None


def test_estop_as_a_run_ends_is_latched_for_the_next_start(manager, monkeypatch):
    close_books = manager._close_books

    def estop_then_close(run):
        manager.estop("viewer gil")  # the engine has made its last step; the run is not finished yet
        close_books(run)

    monkeypatch.setattr(manager, "_close_books", estop_then_close)
    run_id = manager.start(protocol(2), paced=False)
    assert manager.wait(run_id, 120) and manager.store.run(run_id).state is RunState.STOPPED
    with pytest.raises(FaultLatched, match="E-stop pressed by viewer gil"):
        manager.start(protocol(2), paced=False)


def test_a_recorder_failure_faults_the_run_and_the_manager_takes_the_next_one(manager, monkeypatch):
    drain = Recorder._drain

    def drain_until_the_disk_fills(self, *args, **kwargs):
        if self.rows_written > 4000:  # 2 s into the run, long after it is running (no engine events any more)
            raise OSError(errno.ENOSPC, "No space left on device")
        return drain(self, *args, **kwargs)

    monkeypatch.setattr(Recorder, "_drain", drain_until_the_disk_fills)
    run_id = manager.start(protocol(30), paced=True)
    assert manager.wait(run_id, 120)
    record = manager.store.run(run_id)
    assert record.state is RunState.FAULTED and "recording failed" in record.fault_cause
    assert "No space left on device" in manager.latched_fault["cause"]
    fault = manager.store.events(run_id, kind="fault")[0]
    assert 2.0 <= fault.t_s < 3.0  # within a monitor poll or two of the failure, not at the end of the 30 s run
    monkeypatch.setattr(Recorder, "_drain", drain)
    manager.acknowledge("operator hal")
    next_id = manager.start(protocol(2), paced=False)
    assert manager.wait(next_id, 120) and manager.store.run(next_id).state is RunState.STOPPED


def test_an_engine_process_that_cannot_start_leaves_a_faulted_run_and_nothing_running(manager, monkeypatch):
    import multiprocessing.context

    def refuse(self):
        raise OSError(errno.EMFILE, "Too many open files")

    monkeypatch.setattr(multiprocessing.context.SpawnProcess, "start", refuse)
    with pytest.raises(OSError, match="Too many open files"):
        manager.start(protocol(2), paced=False)
    (record,) = manager.store.runs()
    assert record.state is RunState.FAULTED and "could not start" in record.fault_cause
    assert not [t for t in threading.enumerate() if t.name == "hmcl-recorder"]
    monkeypatch.undo()
    run_id = manager.start(protocol(2), paced=False)
    assert manager.wait(run_id, 120) and manager.store.run(run_id).state is RunState.STOPPED


def test_a_finished_runs_metrics_are_computed_once(manager, monkeypatch):
    """Issue 15 item 7: /runs/{id}/metrics recomputed from the whole recording on every call (7.5 s each)."""
    import app.runtime.manager as manager_module

    run_id = manager.start(protocol(3), paced=False)
    assert manager.wait(run_id, 120)
    opened = []
    real_open = manager_module.open_recording
    monkeypatch.setattr(manager_module, "open_recording", lambda path: opened.append(path) or real_open(path))
    first = manager.reader(run_id).metrics()
    assert manager.reader(run_id).metrics() == first and len(first) == 1
    beats = manager.reader(run_id).beats(50)
    assert manager.reader(run_id).beats(50) == beats and len(beats) > 0
    assert len(opened) == 2  # once for the windows, once for the beats
