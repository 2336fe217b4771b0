"""The engine against `hmcl emulator` over UDP on loopback: agreement with the sim driver, loss, a dead target."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from app.engine.run_state import RunState
from app.engine.timing import OverrunPolicy
from app.runtime.manager import RunManager
from app.store.recording import open_recording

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


def start_emulator(*options):
    """An emulator on an OS-chosen loopback port, ending by itself after 40 s: (process, port)."""
    process = subprocess.Popen([sys.executable, "-m", "app", "emulator", "--port", "0", "--design", "sota",
                                "--seed", "5", "--duration", "40", "--realtime", *options],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = process.stdout.readline()
    assert "udp://127.0.0.1:" in line, process.communicate()[1]
    return process, int(line.split("udp://127.0.0.1:")[1].split(",")[0])


TOLERANT = OverrunPolicy(max_missed_cycles=10**6)
"""These tests are about the link; a loaded test machine must not fault them on timing (test_engine_loop does)."""


@pytest.fixture()
def manager(tmp_path):
    manager = RunManager(tmp_path, policy=TOLERANT)
    yield manager
    manager.close()


def steady_metrics(manager, run_id):
    (window,) = manager.segment_metrics(run_id)
    return window["metrics"]


def test_udp_run_against_the_emulator_agrees_with_the_sim_driver_within_ten_percent(manager):
    process, port = start_emulator()
    try:
        udp_id = manager.start(PROTOCOL, driver=f"udp://127.0.0.1:{port}", paced=True)
        assert manager.wait(udp_id, 90)
        assert manager.store.run(udp_id).state is RunState.STOPPED, manager.store.run(udp_id).fault_cause
    finally:
        process.terminate()
        process.communicate(timeout=10)
    sim_id = manager.start(PROTOCOL, driver="sim", paced=False)
    assert manager.wait(sim_id, 90)
    udp, sim = steady_metrics(manager, udp_id), steady_metrics(manager, sim_id)
    for key in ("p_lv", "p_ao"):
        assert udp[key]["e_rmse_mmHg"] == pytest.approx(sim[key]["e_rmse_mmHg"], rel=0.10)
    assert udp["q_pump"]["mean_L_min"] == pytest.approx(sim["q_pump"]["mean_L_min"], rel=0.10)
    assert udp["h_ao"]["mean_mm"] == pytest.approx(sim["h_ao"]["mean_mm"], rel=0.10)


def test_five_percent_loss_is_counted_and_the_run_continues_without_a_trip(manager):
    process, port = start_emulator("--loss", "0.05")
    try:
        run_id = manager.start(PROTOCOL, driver=f"udp://127.0.0.1:{port}", paced=True)
        assert manager.wait(run_id, 90)
    finally:
        process.terminate()
        summary = process.communicate(timeout=10)[0]
    assert manager.store.run(run_id).state is RunState.STOPPED, manager.store.run(run_id).fault_cause
    link = manager.status()["report"]["link"]["sensor"]
    assert link["duplicate"] > 0.8 * link["received"] and '"dropped": ' in summary
    assert int(summary.split('"dropped": ')[1].split(",")[0]) > 0.05 * link["received"]


def test_emulator_killed_mid_run_faults_within_three_periods_and_keeps_the_data(manager):
    process, port = start_emulator()
    run_id = manager.start(PROTOCOL, driver=f"udp://127.0.0.1:{port}", paced=True)
    deadline = time.monotonic() + 60
    while manager.status()["t_s"] < 3.0:
        assert time.monotonic() < deadline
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
