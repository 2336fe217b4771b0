"""The study summary's min / median / max (app/studies/summary.py) equal numpy's over the whole table, and the
memory they take is one column's, not the table's: 100 000 members x 30 outputs (24 MB of float64, 96 MB as the
Python lists the summary once kept) summarised in a few MB, about as much as with 3 outputs. Measured with
tracemalloc (Python and numpy) plus the peak of Arrow's memory pool (Arrow's buffers), not timed."""

import tracemalloc

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from app.studies.runner import BATCH_ROWS
from app.studies.summary import column_ranges

MEMBERS = 100_000


def _rows_file(path, outputs):
    """A members table as the runner writes it (row groups of BATCH_ROWS): the member index, one integer parameter,
    `outputs` float columns with NaN, inf and null in some members, and a text column."""
    rng = np.random.default_rng(7)
    columns = {"member": pa.array(np.arange(MEMBERS)), "seed": pa.array(rng.integers(0, 1000, MEMBERS))}
    for k in range(outputs):
        values = rng.normal(k, 1.0 + k, MEMBERS)
        values[k::997] = np.nan
        values[k + 1::1999] = np.inf
        columns[f"out_{k}"] = pa.array(values, mask=np.arange(MEMBERS) % 3001 == k)
    columns["state"] = pa.array(np.where(np.arange(MEMBERS) % 2, "done", "faulted"))
    table = pa.table(columns)
    pq.write_table(table, path, row_group_size=BATCH_ROWS)
    return table


def _peak_bytes(path) -> tuple[dict, int]:
    """column_ranges(path) and the peak memory it took: tracemalloc's peak plus Arrow's, on Arrow's system pool (a
    process-wide singleton nothing else in the tests uses, so never freed under a live buffer as a temporary proxy
    pool can be; its max_memory() is the peak since the process started: the narrow table is measured first)."""
    default, arrow = pa.default_memory_pool(), pa.system_memory_pool()
    pa.set_memory_pool(arrow)
    tracemalloc.start()
    try:
        ranges = column_ranges(path)
        python_peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
        pa.set_memory_pool(default)
    return ranges, python_peak + arrow.max_memory()


def test_the_summary_is_numpys_over_the_whole_table_in_the_memory_of_one_column(tmp_path):
    _rows_file(tmp_path / "narrow.parquet", 3)
    _, narrow_peak = _peak_bytes(tmp_path / "narrow.parquet")
    table = _rows_file(tmp_path / "wide.parquet", 30)
    ranges, wide_peak = _peak_bytes(tmp_path / "wide.parquet")  # Arrow's part: the larger of the two peaks
    assert set(ranges) == {"seed", *(f"out_{k}" for k in range(30))}  # numbers only, not the member index
    for name in ranges:
        values = table.column(name).to_numpy(zero_copy_only=False).astype(float)
        values[~np.isfinite(values)] = np.nan  # null, NaN and inf are no value
        assert ranges[name] == {"min": np.nanmin(values), "median": np.nanmedian(values), "max": np.nanmax(values)}
    column_bytes = MEMBERS * 8
    print(f"summary peak: {wide_peak / 1e6:.1f} MB with 30 outputs, {narrow_peak / 1e6:.1f} MB with 3 "
          f"(a column: {column_bytes / 1e6:.1f} MB; the table's outputs: {30 * column_bytes / 1e6:.0f} MB)")
    assert wide_peak < 6 * column_bytes  # a few columns' worth (a column, its float copy, nanmedian's copy)
    assert wide_peak < 1.5 * narrow_peak  # flat in the number of outputs
