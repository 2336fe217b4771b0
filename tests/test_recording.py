"""Recording: values round-trip, windows and decimation, live and truncated reads, SIGKILL of the recording process."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from app.engine.execution.run_state import RunState
from app.engine.execution.telemetry import TelemetryBuffer
from app.store.db import RunStore
from app.store.recording import Recorder, open_recording

DT = 0.5e-3
SIGNALS = (("t_s", "s"), ("p_lv_Pa", "Pa"), ("h_ao_m", "m"), ("safe_state", "1"))


def _rows(first: int, n: int) -> np.ndarray:
    """Synthetic telemetry rows first .. first + n − 1 at 2 kHz (a heartbeat-like pressure, a slow level)."""
    t = (first + np.arange(n)) * DT
    return np.column_stack([t, 1.01325e5 + 1.6e4 * np.sin(2 * np.pi * 1.5 * t), 0.035 + 1e-3 * np.sin(t),
                            (np.arange(first, first + n) // 1000) % 2])


def _record(tmp_path, n_rows: int, **options):
    """Write n_rows through a running recorder; return (directory, recorder)."""
    buf = TelemetryBuffer(SIGNALS, capacity=4096)
    recorder = Recorder(buf, tmp_path / "rec", sample_period_s=DT, flush_interval_s=0.02, **options)
    recorder.start()
    for first in range(0, n_rows, 250):
        for row in _rows(first, min(250, n_rows - first)):
            buf.write(row)
        time.sleep(0.002)
    recorder.stop()
    return tmp_path / "rec", recorder


def test_values_units_and_metadata_round_trip(tmp_path):
    directory, recorder = _record(tmp_path, 5000, metadata={"run_id": "r1"}, float32_signals=("h_ao_m",))
    rec = open_recording(directory)
    assert rec.signals == SIGNALS and rec.sample_period_s == DT and rec.metadata == {"run_id": "r1"}
    data = np.concatenate(list(rec.iter_chunks()))
    expected = _rows(0, 5000)
    assert recorder.rows_written == 5000 and recorder.rows_missed == 0
    np.testing.assert_array_equal(data[:, [0, 1, 3]], expected[:, [0, 1, 3]])
    np.testing.assert_array_equal(data[:, 2], expected[:, 2].astype(np.float32))
    assert rec.complete and rec.t_first_s == 0.0 and rec.t_last_s == 4999 * DT
    assert rec.duration_s == pytest.approx(2.5, abs=1e-12)


def test_a_recording_that_never_got_a_row_opens_with_its_schema_and_metadata(tmp_path):
    buf = TelemetryBuffer(SIGNALS, capacity=64)
    Recorder(buf, tmp_path / "rec", sample_period_s=DT, metadata={"run_id": "r0"})  # a crash before any row
    rec = open_recording(tmp_path / "rec")
    assert rec.signals == SIGNALS and rec.metadata == {"run_id": "r0"} and rec.t_first_s is None
    assert [chunk.shape[0] for chunk in rec.iter_chunks()] in ([], [0])


def test_time_window_and_decimation_across_segments(tmp_path):
    directory, _ = _record(tmp_path, 6000, segment_s=0.7, compression=None)
    assert len(list(directory.glob("segment-*.arrows"))) == 5  # 4 full segments of 1400 rows, then 400
    rec = open_recording(directory)
    full = _rows(0, 6000)
    t0, t1, every = 0.61, 2.2, 7
    window = full[(full[:, 0] >= t0) & (full[:, 0] < t1)][::every][:, [1, 0]]
    chunks = list(rec.iter_chunks(["p_lv_Pa", "t_s"], t0=t0, t1=t1, every=every))
    assert len(chunks) > 3  # the window spans several batches and segments
    np.testing.assert_array_equal(np.concatenate(chunks), window)
    assert np.concatenate(list(rec.iter_chunks(["h_ao_m"], t1=0.01))).shape == (20, 1)
    with pytest.raises(ValueError, match="p_rv_Pa"):
        next(rec.iter_chunks(["p_rv_Pa"]))


def test_a_recording_is_readable_while_it_is_written(tmp_path):
    buf = TelemetryBuffer(SIGNALS, capacity=4096)
    recorder = Recorder(buf, tmp_path / "rec", sample_period_s=DT, flush_interval_s=0.02)
    recorder.start()
    for row in _rows(0, 1000):
        buf.write(row)
    deadline = time.monotonic() + 10
    while recorder.rows_written < 1000 and time.monotonic() < deadline:
        time.sleep(0.01)
    live = open_recording(tmp_path / "rec")
    assert not live.complete and live.t_last_s == 999 * DT
    for row in _rows(1000, 1000):
        buf.write(row)
    recorder.stop()
    assert live.complete and live.t_last_s == 1999 * DT
    np.testing.assert_array_equal(np.concatenate(list(live.iter_chunks())), _rows(0, 2000))


def test_a_truncated_last_batch_is_skipped(tmp_path):
    directory, _ = _record(tmp_path, 3000, compression=None)
    rec = open_recording(directory)
    ends = np.cumsum([len(chunk) for chunk in rec.iter_chunks()])
    segment = directory / "segment-000000.arrows"
    size = segment.stat().st_size
    with open(segment, "r+b") as file:
        file.truncate(size - 8 - 100)  # drop the end marker and the tail of the last batch
    cut = open_recording(directory)
    assert not cut.complete
    data = np.concatenate(list(cut.iter_chunks()))
    assert len(data) == ends[-2]
    np.testing.assert_array_equal(data, _rows(0, ends[-2]))


def test_rows_the_ring_overwrote_before_the_recorder_read_them_are_counted(tmp_path):
    buf = TelemetryBuffer(SIGNALS, capacity=32)
    recorder = Recorder(buf, tmp_path / "rec", sample_period_s=DT, start_seq=0)
    for row in _rows(0, 100):
        buf.write(row)
    recorder.start()
    recorder.stop()
    assert (recorder.rows_written, recorder.rows_missed) == (31, 69)
    np.testing.assert_array_equal(np.concatenate(list(open_recording(tmp_path / "rec").iter_chunks())),
                                  _rows(69, 31))
    with pytest.raises(FileExistsError):
        Recorder(buf, tmp_path / "rec", sample_period_s=DT)


_CHILD = """
import sys, time
import numpy as np
from app.engine.execution.telemetry import TelemetryBuffer
from app.store.db import RunStore
from app.store.recording import Recorder
sys.path.insert(0, sys.argv[4])
from test_recording import DT, _rows

buf = TelemetryBuffer.attach(sys.argv[1])
store = RunStore(sys.argv[2])
run_id = store.create_run(protocol_name="sigkill", protocol_revision="1", protocol_text="synthetic",
                          settings={}, rig_design="gear-pump", driver="sim", operator="ci")
store.set_state(run_id, "running", source="engine", t_s=0.0)
recorder = Recorder(buf, sys.argv[3], sample_period_s=DT, metadata={"run_id": run_id})
recorder.start()
print(run_id, flush=True)
start, written = time.monotonic(), 0
while True:  # paced at 2 kHz: every 2 ms, the rows that fell due
    due = int((time.monotonic() - start) / DT) + 1
    for row in _rows(written, due - written):
        buf.write(row)
    written = due
    time.sleep(0.002)
"""


def test_sigkill_loses_at_most_one_second_and_the_run_is_aborted(tmp_path):
    buf = TelemetryBuffer(SIGNALS, capacity=1 << 15, shared=True)
    child = subprocess.Popen([sys.executable, "-c", _CHILD, buf.name, str(tmp_path / "runs.sqlite"),
                              str(tmp_path / "rec"), os.path.dirname(__file__)],
                             stdout=subprocess.PIPE, text=True)
    try:
        run_id = child.stdout.readline().strip()
        deadline = time.monotonic() + 60
        while buf.count < 5000 and time.monotonic() < deadline:  # 2.5 s of recording
            time.sleep(0.01)
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
    finally:
        child.kill()
    assert buf.count >= 5000
    t_kill = buf.latest(1)[0, 0]  # the last row the killed process wrote
    rec = open_recording(tmp_path / "rec")
    assert not rec.complete and rec.metadata == {"run_id": run_id}
    assert t_kill - rec.t_last_s <= 1.0
    data = np.concatenate(list(rec.iter_chunks()))
    np.testing.assert_allclose(data, _rows(0, len(data)), rtol=1e-13, atol=0)
    with RunStore(tmp_path / "runs.sqlite") as store:
        assert store.recovered == (run_id,)
        assert store.run(run_id).state is RunState.ABORTED
        assert store.events(run_id)[-1].new == "aborted"
    print(f"SIGKILL: last row written t={t_kill:.4f} s, last row on disk t={rec.t_last_s:.4f} s, "
          f"lost {t_kill - rec.t_last_s:.4f} s")
    buf.close()
