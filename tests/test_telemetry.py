"""Telemetry ring buffer: wrap-around, overrun accounting, no torn rows under a concurrent writer, shared memory."""

import json
import subprocess
import sys
import threading

import numpy as np
import pytest
from numba import njit, typeof as numba_typeof

from app.engine.execution.telemetry import HOLD_METRICS, HOLD_RECORDING, TelemetryBuffer, decimate, ring_write

SIGNALS = (("t_s", "s"), ("p_lv_Pa", "Pa"), ("h_ao_m", "m"))


def _row(k: int) -> np.ndarray:
    return np.array([k * 0.5e-3, 1e5 + k, 0.035 + 1e-6 * k])


def test_wraparound_keeps_the_newest_rows_in_order_and_counts_the_overwritten():
    buf = TelemetryBuffer(SIGNALS, capacity=8)
    for k in range(20):
        buf.write(_row(k))
    assert buf.count == 20
    rows, next_seq, missed = buf.read_since(0)
    # Slot of row 12 counts as being overwritten by row 20 (the writer's next row): 13..19 remain.
    np.testing.assert_array_equal(rows, np.array([_row(k) for k in range(13, 20)]))
    assert (next_seq, missed) == (20, 13)
    np.testing.assert_array_equal(buf.latest(3), np.array([_row(k) for k in (17, 18, 19)]))
    assert buf.read_since(20)[0].shape == (0, 3)


def test_a_hold_bounds_the_room_of_a_writer_that_waits_and_none_bounds_nothing():
    buf = TelemetryBuffer(SIGNALS, capacity=100)
    buf.write_block(np.array([_row(k) for k in range(80)]))
    assert buf.room() == 100  # no hold: a paced writer's ring, overwritten freely
    buf.hold(HOLD_RECORDING, 0)
    buf.hold(HOLD_METRICS, 60)
    assert buf.room() == 19  # the slowest hold counts; one slot stays for the row being written
    assert not buf.wait_for_room(20, timeout_s=0.02)
    buf.hold(HOLD_RECORDING, 50)
    assert buf.wait_for_room(20, timeout_s=0.02) and buf.room() == 69
    buf.write_block(np.array([_row(k) for k in range(80, 149)]))
    rows, next_seq, missed = buf.read_since(50)
    assert missed == 0 and next_seq == 149 and rows[0, 0] == _row(50)[0]


def test_paged_reads_and_overrun_accounting_add_up():
    buf = TelemetryBuffer(SIGNALS, capacity=16)
    seq, seen, lost = 0, [], 0
    for burst in (5, 3, 40, 1, 15, 0, 16):
        for _ in range(burst):
            buf.write(_row(buf.count))
        while seq < buf.count:
            rows, next_seq, missed = buf.read_since(seq, max_rows=4)
            assert len(rows) + missed == next_seq - seq
            seen.extend(rows[:, 1] - 1e5)
            lost += missed
            seq = next_seq
    assert lost + len(seen) == buf.count == 80
    # The 40-row burst (rows 8..47) overran the 16-row ring and lost 8..32; the last burst of exactly
    # 16 rows loses its first (64), whose slot counts as being overwritten: a read returns <= 15 rows.
    assert lost == 26
    np.testing.assert_array_equal(seen, [k for k in range(80) if not (8 <= k <= 32 or k == 64)])


def test_bad_rows_and_schemas_are_rejected():
    buf = TelemetryBuffer(SIGNALS, capacity=4)
    with pytest.raises(ValueError):
        buf.write(np.zeros(2))
    with pytest.raises(ValueError):
        buf.read_since(1)
    with pytest.raises(ValueError):
        TelemetryBuffer((("t_s", "s"), ("t_s", "s")), capacity=4)
    with pytest.raises(KeyError, match="p_lv_Pa"):
        buf.column("p_rv_Pa")
    assert buf.column("h_ao_m") == 2 and buf.units == ("s", "Pa", "m")


N_COLS = 64
"""Columns of the hammer test: a 512-byte row spans 8 cache lines, so a torn copy is possible."""


@njit(nogil=True, cache=True)
def _write_checksummed_rows(data, header, n_rows, spin):
    """Writer thread body (no GIL): row k = [k, pseudo-random integers..., their sum]."""
    row = np.empty(data.shape[1])
    x = 1.0
    for k in range(n_rows):
        total = float(k)
        row[0] = k
        for j in range(1, data.shape[1] - 1):
            value = float((k * 2654435761 + j * 40503) % 1000003)
            row[j] = value
            total += value
        row[data.shape[1] - 1] = total
        for _ in range(spin):
            x = x * 1.0000001 + 1e-9
        ring_write(data, header, row)
    return x


def _count_bad(rows: np.ndarray, first_seq: int) -> tuple[int, int]:
    """(rows whose checksum fails, rows whose sequence column is not first_seq, first_seq + 1, ...)."""
    torn = np.count_nonzero(rows[:, :-1].sum(axis=1) != rows[:, -1])
    out_of_order = np.count_nonzero(rows[:, 0] != np.arange(first_seq, first_seq + len(rows)))
    return int(torn), int(out_of_order)


def test_a_reader_hammering_a_writer_of_a_million_rows_never_sees_a_torn_row():
    n_rows = 1_000_000
    warm = TelemetryBuffer([(f"s{j}", "1") for j in range(N_COLS)], capacity=16)
    _write_checksummed_rows(warm.data, warm.header, 10, 0)  # compile before the threads start
    buf = TelemetryBuffer([(f"s{j}", "1") for j in range(N_COLS)], capacity=1024)
    stats = {"reads": 0, "rows": 0, "missed": 0, "torn": 0, "out_of_order": 0, "snapshots": 0}

    def reader():
        seq = 0
        while seq < n_rows:
            rows, next_seq, missed = buf.read_since(seq)
            stats["reads"] += 1
            stats["rows"] += len(rows)
            stats["missed"] += missed
            bad = _count_bad(rows, next_seq - len(rows))
            seq = next_seq
            # A whole-ring snapshot starts at the slot the writer is about to overwrite.
            snapshot = buf.latest(buf.capacity)
            stats["snapshots"] += len(snapshot) > 0
            bad_snapshot = _count_bad(snapshot, int(snapshot[0, 0]) if len(snapshot) else 0)
            stats["torn"] += bad[0] + bad_snapshot[0]
            stats["out_of_order"] += bad[1] + bad_snapshot[1]

    thread = threading.Thread(target=reader)
    writer = threading.Thread(target=_write_checksummed_rows, args=(buf.data, buf.header, n_rows, 300))
    thread.start()
    writer.start()
    writer.join()
    thread.join(timeout=30)
    assert not thread.is_alive()
    assert stats["torn"] == 0 and stats["out_of_order"] == 0, stats
    assert stats["rows"] + stats["missed"] == n_rows
    # whether the reader also fell a lap behind depends on scheduling; the overrun path has its own test
    assert stats["rows"] > n_rows // 10 and stats["snapshots"] > 1000, stats


_CHILD = """
import json, sys
import numpy as np
from app.engine.execution.telemetry import TelemetryBuffer
buf = TelemetryBuffer.attach(sys.argv[1])
rows, next_seq, missed = buf.read_since(0)
for k in range(next_seq, next_seq + 100):
    buf.write(np.array([k * 0.5e-3, float(k * k)]))
print(json.dumps({"signals": buf.signals, "n": len(rows), "next": next_seq, "missed": missed,
                  "t_ok": bool(np.all(rows[:, 0] == np.arange(len(rows)) * 0.5e-3)),
                  "p_ok": bool(np.all(rows[:, 1] == np.arange(len(rows)) ** 2.0))}))
buf.close()
"""


def test_shared_memory_buffer_is_read_and_written_by_a_second_process():
    signals = (("t_s", "s"), ("p_ao_Pa", "Pa"))
    buf = TelemetryBuffer(signals, capacity=2048, shared=True)
    try:
        for k in range(1000):
            buf.write(np.array([k * 0.5e-3, float(k * k)]))
        done = subprocess.run([sys.executable, "-c", _CHILD, buf.name], capture_output=True, text=True,
                              timeout=60, check=True)
        child = json.loads(done.stdout)
        assert child == {"signals": [list(s) for s in signals], "n": 1000, "next": 1000, "missed": 0,
                         "t_ok": True, "p_ok": True}
        rows, next_seq, missed = buf.read_since(1000)
        assert (len(rows), next_seq, missed) == (100, 1100, 0)
        np.testing.assert_array_equal(rows[:, 1], np.arange(1000, 1100) ** 2.0)
        # The child's exit did not unlink the block: it can still be attached by name.
        again = TelemetryBuffer.attach(buf.name)
        assert again.count == 1100
        again.close()
    finally:
        name = buf.name
        buf.close()
    with pytest.raises(FileNotFoundError):
        TelemetryBuffer.attach(name)


def test_decimate_keeps_each_buckets_extremes_and_time_span():
    t = np.arange(10_000) * 0.5e-3
    p = np.sin(2 * np.pi * t)
    p[4321] = 7.0  # a spike a stride-decimation would drop
    p[777] = np.nan
    rows = np.column_stack([t, p])
    out = decimate(rows, 100)
    assert out.shape == (100, 2)
    assert np.nanmax(out[:, 1]) == 7.0 and np.isnan(out[:, 1]).sum() == 2
    assert out[0, 0] == 0.0 and out[-1, 0] == t[-1]
    np.testing.assert_array_equal(np.diff(out[:, 0]) >= 0, True)
    finite = ~np.isnan(out[:, 1])
    assert np.nanmin(out[finite, 1]) == pytest.approx(-1.0, abs=1e-5)
    np.testing.assert_array_equal(decimate(rows[:50], 100), rows[:50])


def test_warm_up_loads_the_row_writer_for_this_rings_types_and_writes_no_row():
    """A live link's first row must not wait for numba (issue 15: the first ring_write held the UDP engine's first
    period for tens of ms): warm_up leaves the real call's signature compiled and the ring untouched."""
    buf = TelemetryBuffer(SIGNALS, capacity=8)
    row = _row(3)
    buf.warm_up()
    call = tuple(numba_typeof(value) for value in (buf.data, buf.header, row))
    assert call in ring_write.signatures
    assert buf.count == 0 and not buf.data.any()
    buf.write(row)
    np.testing.assert_array_equal(buf.latest(1), [row])
