"""Min / median / max of every numeric column of a study's rows, read back from its Parquet table one column at a
time once the rows are written: the memory is one column's (8 B a member, plus Arrow's buffers of that column),
whatever the number of outputs, not the table's (tests/test_study_summary.py measures it)."""

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq


def numeric_columns(schema: pa.Schema, leave_out: tuple[str, ...] = ("member",)) -> list[str]:
    """The integer and floating-point columns of schema (not booleans, not text), those named in leave_out excepted."""
    return [f.name for f in schema if f.name not in leave_out
            and (pa.types.is_floating(f.type) or pa.types.is_integer(f.type))]


def as_floats(column: pa.ChunkedArray) -> np.ndarray:
    """A numeric column as float64, null and non-finite values NaN."""
    values = column.to_numpy(zero_copy_only=False).astype(float)
    values[~np.isfinite(values)] = np.nan
    return values


def column_ranges(path: Path) -> dict:
    """`{column: {min, median, max}}` over the members that have a finite value, for every numeric column of the
    table at path (parameters included; the member index and columns with no finite value left out)."""
    ranges = {}
    with pq.ParquetFile(path) as table_file:
        for name in numeric_columns(table_file.schema_arrow):
            values = as_floats(table_file.read(columns=[name]).column(0))
            if np.isfinite(values).any():
                ranges[name] = {"min": float(np.nanmin(values)), "median": float(np.nanmedian(values)),
                                "max": float(np.nanmax(values))}
    return ranges
