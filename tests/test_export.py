"""Exports of a recording in CSV, Parquet, MAT and HDF5, each read back with its own library."""

import io
import json

import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import scipy.io

from app.engine.execution.telemetry import TelemetryBuffer
from app.engine.execution.documents import EngineWarning, Parameter, State
from app.store.db import Event
from app.store.export import BLOCK_ROWS, ExportError, envelope_chunks, prepare_export
from app.store.recording import Recorder, open_recording
from app.units import P_ATM_PA, PA_PER_MMHG

DT = 0.5e-3
SIGNALS = (("t_s", "s"), ("p_lv_Pa", "Pa"), ("h_ao_m", "m"), ("q_pump_m3_s", "m3/s"), ("pump_speed_Hz", "1/s"),
           ("x_hv_steps", "steps"), ("sat_lv", "1"))
CLINICAL = ("t_s", "p_lv_mmHg", "h_ao_mm", "q_pump_L_min", "pump_speed_rpm", "x_hv_steps", "sat_lv")
UNITS = dict(zip(CLINICAL, ("s", "mmHg", "mm", "L/min", "rpm", "steps", "1")))
N_ROWS = 130_000  # 65 s: two 40 s segment files, several export blocks
EVENTS = [Event(1, "r1", None, "2026-12-13T14:00:00.000+00:00", "state", "api", "idle", "running", "start", None,
                State(run_id="r1", source="api", old="idle", new="running", message="start")),
          Event(2, "r1", 12.5, "2026-12-13T14:00:12.500+00:00", "parameter", "token:3:bench", 60, 90, "hr_bpm 60 -> 90",
                {"name": "hr_bpm"}, Parameter(run_id="r1", t_s=12.5, source="token:3:bench", name="hr_bpm", old=60,
                                              new=90)),
          Event(3, "r1", 20.0, "2026-12-13T14:00:20.000+00:00", "warning", "safety", None, "warn", "h_ao ≥ 45 mm", None,
                EngineWarning(run_id="r1", t_s=20.0, source="safety", message="h_ao ≥ 45 mm"))]


def _rows(first: int, n: int) -> np.ndarray:
    """Known values: 100 + 20 sin mmHg gauge, 35 mm, 5 L/min, 80 rev/s = 4800 rpm, a step count, a flag."""
    k = first + np.arange(n)
    t = k * DT
    return np.column_stack([t, P_ATM_PA + (100.0 + 20.0 * np.sin(2 * np.pi * 1.5 * t)) * PA_PER_MMHG,
                            0.035 + 1e-3 * np.sin(t), np.full(n, 5.0 / 60000.0), np.full(n, 80.0), k % 1300,
                            (k // 700) % 2])


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    directory = tmp_path_factory.mktemp("export") / "rec"
    buffer = TelemetryBuffer(SIGNALS, capacity=1 << 16)
    recorder = Recorder(buffer, directory, sample_period_s=DT, flush_interval_s=0.01, segment_s=40.0,
                        float32_signals=("h_ao_m",), metadata={"run_id": "r1"}, fsync=False)
    recorder.start()
    for first in range(0, N_ROWS, 20000):
        for row in _rows(first, min(20000, N_ROWS - first)):
            buffer.write(row)
        while recorder.rows_written < min(first + 20000, N_ROWS):
            recorder.join(0.01)
    recorder.stop()
    return open_recording(directory)


def _expected(recording, t0=None, t1=None, every=1) -> np.ndarray:
    """The recording's rows in clinical units, by the conversions written out."""
    data = np.concatenate(list(recording.iter_chunks(None, t0, t1, every)))
    return np.column_stack([data[:, 0], (data[:, 1] - P_ATM_PA) / PA_PER_MMHG, data[:, 2] * 1e3, data[:, 3] * 60000.0,
                            data[:, 4] * 60.0, data[:, 5], data[:, 6]])


def _export(recording, fmt, **selection) -> tuple[bytes, int]:
    export = prepare_export(recording, fmt, events=EVENTS, metadata={"run_id": "r1"}, name="r1", **selection)
    assert export.filename == f"r1.{'h5' if fmt == 'h5' else fmt}"
    chunks = list(export.chunks)
    return b"".join(chunks), len(chunks)


def test_conversions_are_the_known_clinical_values(recording):
    expected = _expected(recording, t1=1.0)
    assert recording.duration_s > 60.0  # spans two 40 s segment files
    np.testing.assert_allclose(expected[:, 2], 35.0, atol=1.01)
    np.testing.assert_allclose(expected[:, 3:5], [[5.0, 4800.0]] * len(expected), rtol=1e-12)
    np.testing.assert_allclose(expected[:, 1], 100.0 + 20.0 * np.sin(2 * np.pi * 1.5 * expected[:, 0]), atol=1e-9)


def test_csv_round_trip_with_metadata_and_events(recording):
    data, n_chunks = _export(recording, "csv")
    text = data.decode()
    comments = [line for line in text.splitlines() if line.startswith("#")]
    units = json.loads(next(c for c in comments if c.startswith("# units "))[8:])
    metadata = json.loads(next(c for c in comments if c.startswith("# metadata "))[11:])
    events = [json.loads(c[8:]) for c in comments if c.startswith("# event ")]
    assert units == UNITS and metadata["recording"] == {"run_id": "r1"} and metadata["sample_period_s"] == DT
    assert [(e["kind"], e["t_s"], json.loads(e["new_json"])) for e in events] == [
        ("state", None, "running"), ("parameter", 12.5, 90), ("warning", 20.0, "warn")]
    table = pa.csv.read_csv(io.BytesIO("\n".join(l for l in text.splitlines() if not l.startswith("#")).encode()))
    assert table.column_names == list(CLINICAL)
    np.testing.assert_array_equal(np.column_stack([table[c].to_numpy() for c in CLINICAL]), _expected(recording))
    assert n_chunks >= N_ROWS // BLOCK_ROWS  # streamed block by block


def test_parquet_round_trip_with_units_and_events(recording):
    data, n_chunks = _export(recording, "parquet", t0=1.25, t1=50.0, every=7)
    table = pq.read_table(pa.BufferReader(data))
    assert table.column_names == list(CLINICAL)
    assert {f.name: f.metadata[b"unit"].decode() for f in table.schema} == UNITS
    np.testing.assert_array_equal(np.column_stack([table[c].to_numpy() for c in CLINICAL]),
                                  _expected(recording, 1.25, 50.0, 7))
    meta = table.schema.metadata
    assert json.loads(meta[b"hmcl"])["every"] == 7 and json.loads(meta[b"units"]) == UNITS
    assert [e["id"] for e in json.loads(meta[b"events"])] == [1, 2, 3]
    assert [e["message"] for e in json.loads(meta[b"parameters"])] == ["hr_bpm 60 -> 90"]
    assert n_chunks >= 2


def test_mat_round_trip(recording):
    data, _ = _export(recording, "mat", signals=["q_pump_m3_s", "p_lv_Pa"], t1=30.0, every=3)
    mat = scipy.io.loadmat(io.BytesIO(data))
    expected = _expected(recording, None, 30.0, 3)
    np.testing.assert_array_equal(mat["t_s"][:, 0], expected[:, 0])
    np.testing.assert_array_equal(mat["p_lv_mmHg"][:, 0], expected[:, 1])
    np.testing.assert_array_equal(mat["q_pump_L_min"][:, 0], expected[:, 3])
    assert "h_ao_mm" not in mat
    assert mat["units"]["p_lv_mmHg"][0, 0][0] == "mmHg" and mat["units"]["t_s"][0, 0][0] == "s"
    events = mat["events"][0, 0]
    assert [k[0] for k in events["kind"][:, 0]] == ["state", "parameter", "warning"]
    np.testing.assert_array_equal(events["t_s"][:, 0], [np.nan, 12.5, 20.0])
    assert [m[0] for m in mat["parameters"][0, 0]["message"][:, 0]] == ["hr_bpm 60 -> 90"]
    assert json.loads(mat["hmcl"][0, 0]["metadata_json"][0])["t1_s"] == 30.0


def test_hdf5_round_trip(recording):
    data, _ = _export(recording, "h5", t0=10.0)
    with h5py.File(io.BytesIO(data), "r") as h5:
        assert set(h5["signals"]) == set(CLINICAL)
        assert {name: h5["signals"][name].attrs["unit"] for name in CLINICAL} == UNITS
        got = np.column_stack([h5["signals"][name][:] for name in CLINICAL])
        np.testing.assert_array_equal(got, _expected(recording, 10.0))
        assert [k.decode() for k in h5["events/kind"][:]] == ["state", "parameter", "warning"]
        assert [m.decode() for m in h5["events/message"][:]][2] == "h_ao ≥ 45 mm"
        assert [m.decode() for m in h5["parameters/message"][:]] == ["hr_bpm 60 -> 90"]
        assert json.loads(h5.attrs["metadata"])["t0_s"] == 10.0 and json.loads(h5.attrs["units"]) == UNITS


def test_minmax_keeps_every_peak_that_every_nth_thinning_loses(recording):
    """Blocks of 333 rows (not a divisor of the recording's batches): each block's min and max, in clinical units."""
    data, _ = _export(recording, "parquet", t0=0.5, t1=60.0, every=333, reduce="minmax")
    table = pq.read_table(pa.BufferReader(data))
    rows = _expected(recording, 0.5, 60.0)
    blocks = [rows[i:i + 333] for i in range(0, len(rows), 333)]
    expected = np.empty((2 * len(blocks), rows.shape[1]))
    expected[0::2] = [block.min(axis=0) for block in blocks]
    expected[1::2] = [block.max(axis=0) for block in blocks]
    np.testing.assert_array_equal(np.column_stack([table[c].to_numpy() for c in CLINICAL]), expected)
    assert json.loads(table.schema.metadata[b"hmcl"])["reduce"] == "minmax"
    thinned = pq.read_table(pa.BufferReader(_export(recording, "parquet", t0=0.5, t1=60.0, every=333)[0]))
    kept, lost = (_beat_peaks_mmHg(t["t_s"].to_numpy(), t["p_lv_mmHg"].to_numpy()) for t in (table, thinned))
    assert kept.min() > 119.9  # every beat keeps its peak (100 + 20 mmHg) within the sampling of the wave itself
    assert (lost < 119.0).mean() > 0.3  # every 333rd row of the 1.5 Hz wave misses most beats' peaks


def test_minmax_blocks_skip_lost_frames_and_count_twice_toward_the_mat_limit(recording, monkeypatch):
    chunks = [[np.array([0.0, 1.0, 2.0, 3.0]), np.array([5.0, np.nan, 7.0, np.nan])], [np.array([4.0, 5.0]),
                                                                                    np.array([np.nan, np.nan])]]
    (t, p), (t_last, p_last) = envelope_chunks(iter(chunks), 3)
    np.testing.assert_array_equal(t, [0.0, 2.0])
    np.testing.assert_array_equal(p, [5.0, 7.0])  # the lost frame (NaN) does not blank its block
    np.testing.assert_array_equal(t_last, [3.0, 5.0])
    assert np.isnan(p_last).all()  # a block with no sample at all stays NaN
    rows = round(recording.duration_s / DT)
    monkeypatch.setattr("app.store.export._MAT_MAX_BYTES", 8 * (rows + 10))
    prepare_export(recording, "mat", every=1)  # fits
    with pytest.raises(ExportError) as error:
        prepare_export(recording, "mat", every=1, reduce="minmax")  # two rows a block: twice as many
    assert error.value.field == "every"


def _beat_peaks_mmHg(t: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The largest pressure of each whole 1.5 Hz beat of the synthetic recording."""
    beat = np.floor(t * 1.5).astype(int)
    return np.array([p[beat == b].max() for b in np.unique(beat)[1:-1]])


def test_an_empty_window_still_makes_readable_files(recording):
    t_late = recording.t_last_s + 10.0
    assert pq.read_table(pa.BufferReader(_export(recording, "parquet", t0=t_late)[0])).num_rows == 0
    assert scipy.io.loadmat(io.BytesIO(_export(recording, "mat", t0=t_late)[0]))["t_s"].size == 0
    with h5py.File(io.BytesIO(_export(recording, "h5", t0=t_late)[0]), "r") as h5:
        assert h5["signals/t_s"].shape == (0,)


@pytest.mark.parametrize("selection,field", [
    ({"fmt": "xlsx"}, "format"), ({"signals": ["p_rv_Pa"]}, "signals"), ({"t0": float("nan")}, "t0"),
    ({"t1": float("inf")}, "t1"), ({"t0": 5.0, "t1": 5.0}, "t1"), ({"every": 0}, "every"), ({"every": 10**7}, "every"),
    ({"reduce": "mean"}, "reduce"),
])
def test_bad_selections_name_the_field(recording, selection, field):
    fmt = selection.pop("fmt", "csv")
    with pytest.raises(ExportError) as error:
        prepare_export(recording, fmt, **selection)
    assert error.value.field == field
