"""The engine against `hmcl emulator` over UDP on loopback: agreement with the sim driver, loss, a dead target.

Both sides run as on a host with both ends of the link: the engine process at SCHED_FIFO pinned to the real-time
CPU, the emulator (--realtime) one priority above it on the same CPU (engine_process.request_realtime_priority).
"""

import json
import os
import re
import select
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from app.engine.execution.run_state import RunState
from app.runtime.engine_process import REALTIME_PRIORITY, realtime_cpu, request_realtime_priority
from app.store.recording import open_recording

pytestmark = pytest.mark.realtime_link

PROTOCOL = """
name: udp-test
description: partial support, 91 bpm
rig: sota
controller: {kind: mimo}
realism: {profile: default, seed: 5}
segments:
  - name: steady
    duration_s: 12
    condition: partial
    hr_bpm: 91
    analysis: {start_s: 6, end_s: 12}
"""

STARTUP_TIMEOUT_S = 120.0
"""Time allowed for an emulator to print its listening line (a cold numba cache compiles first)."""
EMULATOR_LIFETIME_S = "300"
"""--duration of a test's emulator: it outlives a slow engine start-up on a loaded machine (seen: 25 s before
the first frame), and ends by itself should the test process die before its fixture kills it."""

@pytest.fixture()
def emulators():
    """start(*options) -> (process, port, scheduling) of a real-time emulator; every one is killed at the end."""
    started = []

    def start(*options):
        process = subprocess.Popen([sys.executable, "-m", "app", "emulator", "--port", "0", "--insecure-loopback", "--design", "sota",
                                    "--seed", "5", "--duration", EMULATOR_LIFETIME_S, "--realtime", *options],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        started.append(process)
        ready, _, _ = select.select([process.stdout], [], [], STARTUP_TIMEOUT_S)
        line = process.stdout.readline() if ready else ""
        match = re.search(r"udp://127\.0\.0\.1:(\d+),.*scheduling (.*)$", line)
        assert match, f"emulator did not start: {line!r}"
        return process, int(match.group(1)), match.group(2)

    yield start
    for process in started:
        if process.poll() is None:
            process.kill()
        process.communicate()


def stop_emulator(process) -> dict:
    """SIGTERM an emulator; its JSON counters."""
    process.terminate()
    return json.loads(process.communicate(timeout=10)[0].strip().splitlines()[-1])


def fault_context(manager, run_id, counters) -> str:
    """Why a run did not stop cleanly: its fault, the emulator's counters and the recorded rows before the trip."""
    record = manager.store.run(run_id)
    names = ["t_s", "sensor_t_s", "sensor_p_lv_Pa", "sensor_p_ao_Pa", "sensor_h_lv_m", "late_s", "tripped"]
    rows = np.concatenate(list(open_recording(manager.recording_dir(run_id)).iter_chunks(names)))
    tripped = np.flatnonzero(rows[:, -1] == 1.0)
    end = tripped[0] + 1 if tripped.size else len(rows)
    table = "\n".join(" ".join(f"{v:.6f}" for v in row) for row in rows[max(0, end - 12):end])
    return f"{record.state} {record.fault_cause}; emulator {counters}\n{' '.join(names)}\n{table}"


def steady_metrics(manager, run_id):
    (window,) = manager.reader(run_id).metrics()
    return window["metrics"]


@pytest.mark.parametrize("pin", [True, False])
def test_realtime_priority_pins_only_the_calling_thread_and_only_when_asked(pin):
    before = os.sched_getaffinity(0), os.sched_getscheduler(0)
    seen = {}

    def probe():
        seen["report"] = request_realtime_priority(REALTIME_PRIORITY + 1, pin=pin)
        seen["policy"], seen["cpus"] = os.sched_getscheduler(0), os.sched_getaffinity(0)
        seen["priority"] = os.sched_getparam(0).sched_priority

    thread = threading.Thread(target=probe)
    thread.start()
    thread.join()
    cpu = realtime_cpu()
    assert cpu == max(before[0])
    if seen["report"].startswith("normal"):  # no permission for SCHED_FIFO: nothing changes
        assert seen["policy"] == before[1] and seen["cpus"] == before[0]
    else:
        assert seen == {"report": f"SCHED_FIFO {REALTIME_PRIORITY + 1}" + (f" on CPU {cpu}" if pin else ""),
                        "policy": os.SCHED_FIFO, "cpus": {cpu} if pin else before[0],
                        "priority": REALTIME_PRIORITY + 1}
    assert (os.sched_getaffinity(0), os.sched_getscheduler(0)) == before


def test_udp_run_against_the_emulator_agrees_with_the_sim_driver_within_ten_percent(manager, emulators):
    process, port, emulator_scheduling = emulators()
    udp_id = manager.start(PROTOCOL, driver=f"udp://127.0.0.1:{port}?insecure-loopback", paced=True)
    assert manager.wait(udp_id, 120)
    counters = stop_emulator(process)
    assert manager.store.run(udp_id).state is RunState.STOPPED, fault_context(manager, udp_id, counters)
    engine_scheduling = manager.reader().status()["report"]["scheduling"]
    if engine_scheduling.startswith("SCHED_FIFO"):  # both on the real-time CPU, the target above the engine
        assert emulator_scheduling == f"SCHED_FIFO {REALTIME_PRIORITY + 1} on CPU {realtime_cpu()}"
        assert engine_scheduling == f"SCHED_FIFO {REALTIME_PRIORITY} on CPU {realtime_cpu()}"
    sim_id = manager.start(PROTOCOL, driver="sim", paced=False)
    assert manager.wait(sim_id, 120)
    udp, sim = steady_metrics(manager, udp_id), steady_metrics(manager, sim_id)
    for key in ("p_lv", "p_ao"):
        assert udp[key]["e_rmse_mmHg"] == pytest.approx(sim[key]["e_rmse_mmHg"], rel=0.10)
    assert udp["q_pump"]["mean_L_min"] == pytest.approx(sim["q_pump"]["mean_L_min"], rel=0.10)
    assert udp["h_ao"]["mean_mm"] == pytest.approx(sim["h_ao"]["mean_mm"], rel=0.10)


def test_five_percent_loss_is_counted_and_the_run_continues_without_a_trip(manager, emulators):
    process, port, _ = emulators("--loss", "0.05")
    run_id = manager.start(PROTOCOL, driver=f"udp://127.0.0.1:{port}?insecure-loopback", paced=True)
    assert manager.wait(run_id, 120)
    counters = stop_emulator(process)
    assert manager.store.run(run_id).state is RunState.STOPPED, fault_context(manager, run_id, counters)
    link = manager.reader().status()["report"]["link"]["sensor"]
    assert link["duplicate"] > 0.8 * link["received"]
    assert counters["dropped"] > 0.05 * link["received"]


def test_emulator_killed_mid_run_faults_within_three_periods_and_keeps_the_data(manager, emulators):
    process, port, _ = emulators()
    run_id = manager.start(PROTOCOL, driver=f"udp://127.0.0.1:{port}?insecure-loopback", paced=True)
    deadline = time.monotonic() + 120
    while manager.reader().status()["t_s"] < 3.0:
        assert time.monotonic() < deadline and manager.reader().status()["state"] in ("idle", "running")
        time.sleep(0.05)
    os.kill(process.pid, signal.SIGKILL)
    process.communicate()
    assert manager.wait(run_id, 60)
    record = manager.store.run(run_id)
    assert record.state is RunState.FAULTED and "watchdog" in record.fault_cause
    recording = open_recording(manager.recording_dir(run_id))
    rows = np.concatenate(list(recording.iter_chunks(["t_s", "sensor_p_lv_Pa", "tripped", "command_safe_state"])))
    first_trip = np.flatnonzero(rows[:, 2] == 1.0)[0]
    assert rows[first_trip, 3] == 1.0 and rows[first_trip, 0] >= 3.0
    # the third period in a row without a frame trips, and the data before it is on disk
    assert np.all(np.isnan(rows[first_trip - 2:first_trip + 1, 1])) and not np.isnan(rows[first_trip - 3, 1])
    assert np.isfinite(rows[:first_trip - 3, 1]).mean() > 0.99
