"""Streaming exports of a recording: CSV, Parquet, MAT (v5) and HDF5, in clinical units, with events.

`prepare_export(recording, fmt, signals=, t0=, t1=, every=, reduce=, events=, metadata=)` checks the selection
(ExportError naming the field and the allowed values) and returns an `Export`: media type, file name
and `chunks()`, a generator of bytes for a StreamingResponse. The time signal always comes first.
Columns are renamed to their clinical unit (app/store/clinical.py: `p_lv_Pa` -> `p_lv_mmHg` gauge);
every format names each column's unit and carries the metadata (recording and caller's, the window,
the decimation), the run's events (`app.store.db.Event`) and its parameter log (the events of kind
`parameter`):

- csv: `#` comment lines first (format, metadata JSON, units JSON, one `# event {json}` per event;
  `pandas.read_csv(comment="#")` skips them), then a header row and the rows (pyarrow.csv).
- parquet: one table; each field's unit in its metadata; metadata, units, events and parameters as
  JSON in the file's key-value metadata (a Parquet file holds one table). Row groups of ROW_GROUP_ROWS.
- mat: MATLAB v5 (scipy.io.loadmat reads it): each signal a column vector named as its column,
  structs `hmcl` (metadata, JSON text), `units`, `events` and `parameters` (struct of columns).
  scipy.io.savemat writes the header and the small variables; the signal vectors are miMATRIX
  elements of the MAT-file v5 format (a v5 variable must stay below 2 GiB), filled in one pass
  (savemat writes each variable from one array in memory: it cannot take a vector in pieces).
- h5: HDF5 (h5py): `/signals/<column>` chunked float64 datasets with attribute `unit`, groups
  `/events` and `/parameters` of columns, root attributes `metadata` and `units` (JSON). HDF5 files
  are not written front to back, so the file is built in a temporary file on disk and then streamed.

Memory: one block of BLOCK_ROWS rows (Parquet: ROW_GROUP_ROWS), one buffer refilled column by column
from the recording (Recording.iter_columns reads one batch at a time), and the bytes of one block's
output; Parquet adds its footer's index of the row groups written so far. CSV and Parquet stream as
they are written, in pieces of about STREAM_BYTES. MAT and HDF5 count the rows in a pass over the time
column alone, fill a temporary file on disk (MAT: each signal vector is contiguous, so all are filled
by seeking, in one pass over the recording) and stream it: their first byte leaves only when the file
is complete. After an export the freed memory is handed back to the OS (`_released`).
"""

import io
import json
import math
import struct
import tempfile
from collections.abc import Iterator, Sequence
from typing import NamedTuple

import numpy as np
import pyarrow as pa

from app.store.clinical import ClinicalColumn, clinical_column
from app.store.recording import Recording

FORMATS = {
    "csv": ("text/csv; charset=utf-8", "csv"),
    "parquet": ("application/vnd.apache.parquet", "parquet"),
    "mat": ("application/x-matlab-data", "mat"),
    "h5": ("application/x-hdf5", "h5"),
}
"""Format -> (media type, file extension)."""

BLOCK_ROWS = 16384
"""Rows gathered before a block is written (an HDF5 chunk, a MAT or CSV write): 5 MB at 40 signals."""
ROW_GROUP_ROWS = 32768
"""Rows of a Parquet row group (one block of the Parquet export): 10 MB at 40 signals. Larger than BLOCK_ROWS
because the Parquet writer keeps the footer's index of every row group until the file ends, about 0.85 kB
per column per row group: 7.5 MB per hour of 2 kHz recording at 40 signals (twice that at BLOCK_ROWS);
for exports of up to some hours, larger groups hold more in the block than they save in the footer."""
CSV_ROWS = 2048
"""Rows of a block formatted as CSV text at a time: about 1.6 MB of text at 40 signals."""
STREAM_BYTES = 1 << 20
"""Size of the pieces an export is streamed in, bytes (CSV and Parquet: at least, up to a writer's next write)."""
MAX_EVERY = 1_000_000
"""Largest decimation factor."""
_MAT_MAX_BYTES = 2**31 - 1
"""A MAT v5 variable's data must stay below 2 GiB."""


class ExportError(ValueError):
    """An export selection that cannot be served: `field` is the offending parameter."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field, self.message = field, message


class Export(NamedTuple):
    """A prepared export: what to send and how to call it."""

    media_type: str
    filename: str
    chunks: Iterator[bytes]


REDUCTIONS = ("every", "minmax")
"""How `every` thins the rows: every: each n-th row; minmax: per block of n rows, two rows, each column's minimum
and then its maximum (a plot's envelope: a heartbeat's peak survives any n)."""


def envelope_chunks(chunks: Iterator[list[np.ndarray]], n: int) -> Iterator[list[np.ndarray]]:
    """Min/max envelope of consecutive column chunks, per block of n rows across chunk boundaries: two rows a block,
    each column's minimum then maximum (the rising time column gives the block's first, then last time). NaN rows
    (lost frames) are skipped: a block is NaN only where all of its rows are. The last block may be shorter."""
    carry: list[np.ndarray] | None = None
    for chunk in chunks:
        if carry is not None:
            chunk = [np.concatenate((kept, values)) for kept, values in zip(carry, chunk)]
        full = len(chunk[0]) // n * n
        if full:
            yield [_min_max_pairs(values[:full].reshape(-1, n)) for values in chunk]
        carry = [values[full:].copy() for values in chunk]
    if carry is not None and len(carry[0]):
        yield [_min_max_pairs(values.reshape(1, -1)) for values in carry]


def _min_max_pairs(blocks: np.ndarray) -> np.ndarray:
    pairs = np.empty(2 * blocks.shape[0])
    pairs[0::2] = np.fmin.reduce(blocks, axis=1)
    pairs[1::2] = np.fmax.reduce(blocks, axis=1)
    return pairs


class _Plan(NamedTuple):
    recording: Recording
    columns: list[ClinicalColumn]
    t0: float | None
    t1: float | None
    every: int
    reduce: str
    metadata: dict
    events: list[dict]
    parameters: list[dict]

    @property
    def names(self) -> list[str]:
        return [c.source for c in self.columns]

    @property
    def units(self) -> dict:
        return {c.name: c.unit for c in self.columns}

    def blocks(self, block_rows: int = BLOCK_ROWS) -> Iterator[list[np.ndarray]]:
        """The selected rows in clinical units, one contiguous float64 array per column, in blocks of exactly
        block_rows rows (the last one shorter), so that blocks fill whole HDF5 chunks and Parquet row groups.

        The arrays are one buffer filled again for every block: a block is valid until the next is asked for
        (every writer here is done with it by then), so an export holds one block, never two.
        """
        block = [np.empty(block_rows) for _ in self.columns]
        filled = 0
        for chunk in self._chunks(self.names):
            used, rows = 0, len(chunk[0])
            while used < rows:
                take = min(rows - used, block_rows - filled)
                for out, values in zip(block, chunk):
                    out[filled:filled + take] = values[used:used + take]
                used, filled = used + take, filled + take
                if filled == block_rows:
                    yield self._clinical(block, filled)
                    filled = 0
        if filled:
            yield self._clinical(block, filled)

    def _clinical(self, block: list[np.ndarray], rows: int) -> list[np.ndarray]:
        """The first `rows` of the block's SI columns, converted in place to clinical units."""
        for column, out in zip(self.columns, block):
            if column.convert is not None:
                out[:rows] = column.convert(out[:rows])
        return [out[:rows] for out in block]

    def _chunks(self, names: list[str]) -> Iterator[list[np.ndarray]]:
        """The selected rows of the named signals in SI, thinned by `every` as `reduce` says."""
        if self.reduce == "minmax":
            return envelope_chunks(self.recording.iter_columns(names, self.t0, self.t1), self.every)
        return self.recording.iter_columns(names, self.t0, self.t1, self.every)

    def row_count(self) -> int:
        """Rows in the selection (a pass over the time column)."""
        return sum(len(c[0]) for c in self._chunks([self.recording.time_signal]))


def _event_dict(event) -> dict:
    """An app.store.db.Event as a flat dict of export columns (JSON text for old, new and data)."""
    return {"id": event.id, "t_s": event.t_s, "wall_utc": event.wall_utc, "kind": event.kind, "source": event.source,
            "old_json": json.dumps(event.old), "new_json": json.dumps(event.new), "message": event.message,
            "data_json": json.dumps(event.data)}


EVENT_COLUMNS = ("id", "t_s", "wall_utc", "kind", "source", "old_json", "new_json", "message", "data_json")


def _finite_or_none(name: str, value: float | None) -> float | None:
    if value is not None and not math.isfinite(value):
        raise ExportError(name, f"{value} is not a finite time in s")
    return value


def prepare_export(recording: Recording, fmt: str, *, signals: Sequence[str] | None = None, t0: float | None = None,
                   t1: float | None = None, every: int = 1, reduce: str = "every", events: Sequence = (),
                   metadata: dict | None = None, name: str = "recording") -> Export:
    """Check the selection and return the export (module docstring); ExportError naming the bad field."""
    if fmt not in FORMATS:
        raise ExportError("format", f"'{fmt}' is not an export format (allowed: {', '.join(FORMATS)})")
    recorded = dict(recording.signals)
    wanted = list(recorded) if not signals else list(dict.fromkeys(signals))
    unknown = [s for s in wanted if s not in recorded]
    if unknown:
        raise ExportError("signals", f"{', '.join(unknown)} not recorded (allowed: {', '.join(recorded)})")
    t0, t1 = _finite_or_none("t0", t0), _finite_or_none("t1", t1)
    if t0 is not None and t1 is not None and t1 <= t0:
        raise ExportError("t1", f"{t1:g} s must be after t0 = {t0:g} s")
    if not 1 <= every <= MAX_EVERY:
        raise ExportError("every", f"{every} is outside the allowed range 1-{MAX_EVERY}")
    if reduce not in REDUCTIONS:
        raise ExportError("reduce", f"'{reduce}' is not a reduction (allowed: {', '.join(REDUCTIONS)})")
    t_last = recording.t_last_s
    if t_last is not None:  # what is on disk now: a recording still being written grows no further here
        t1 = min(t1, t_last + recording.sample_period_s / 2) if t1 is not None else t_last + recording.sample_period_s / 2
    time_signal = recording.time_signal
    names = [time_signal] + [s for s in wanted if s != time_signal]
    columns = [clinical_column(s, recorded[s]) for s in names]
    event_rows = [_event_dict(e) for e in events]
    info = {"format": "hmcl-export/1", "source": name, "recording": recording.metadata,
            "sample_period_s": recording.sample_period_s * every if reduce == "every" else None,
            "t0_s": t0, "t1_s": t1, "every": every, "reduce": reduce, **(metadata or {})}
    plan = _Plan(recording, columns, t0, t1, every, reduce, info, event_rows,
                 [e for e in event_rows if e["kind"] == "parameter"])
    if fmt == "mat":
        _check_mat(recording, columns, t0, t1, every / 2 if reduce == "minmax" else every)
    media_type, extension = FORMATS[fmt]
    writer = {"csv": _csv_chunks, "parquet": _parquet_chunks, "mat": _mat_chunks, "h5": _h5_chunks}[fmt]
    return Export(media_type, f"{name}.{extension}", _released(writer(plan)))


def _released(chunks: Iterator[bytes]) -> Iterator[bytes]:
    """The chunks, then the memory the export freed handed back to the OS (Arrow's pool; with the system
    allocator, glibc's malloc_trim of every arena): else each long export leaves tens of MB resident."""
    try:
        yield from chunks
    finally:
        pa.default_memory_pool().release_unused()


def _check_mat(recording: Recording, columns: list[ClinicalColumn], t0: float | None, t1: float | None,
               source_rows_per_row: float) -> None:
    """ExportError unless every column can be a MATLAB v5 variable: its name, and below 2 GiB of data (recorded rows
    per exported row: every, or every / 2 for the two rows of a min/max block)."""
    bad_names = [c.name for c in columns if len(c.name) > 63 or not c.name.isidentifier()]
    if bad_names:
        raise ExportError("signals", f"{', '.join(bad_names)} cannot be MATLAB variable names (up to 63 "
                                     "letters, digits and _)")
    first, last = recording.t_first_s, recording.t_last_s
    if first is None:
        return
    span_s = min(last, t1 if t1 is not None else last) - max(first, t0 if t0 is not None else first)
    rows = span_s / (recording.sample_period_s * source_rows_per_row) + 2
    if 8 * rows > _MAT_MAX_BYTES:
        raise ExportError("every", f"about {rows:.0f} rows per signal exceed a MAT v5 variable's 2 GiB (allowed: "
                                   f"up to {_MAT_MAX_BYTES // 8} rows); raise every, narrow t0-t1, or use h5")


def _csv_chunks(plan: _Plan) -> Iterator[bytes]:
    import pyarrow.csv as pa_csv  # here: the format modules load with the first export in their format

    lines = ["# hmcl recording export (CSV); lines starting with # are metadata",
             f"# metadata {json.dumps(plan.metadata)}", f"# units {json.dumps(plan.units)}"]
    lines += [f"# event {json.dumps(e)}" for e in plan.events]
    yield ("\n".join(lines) + "\n").encode()
    schema = pa.schema([(c.name, pa.float64()) for c in plan.columns])
    sink = _Sink()
    with pa_csv.CSVWriter(sink, schema, write_options=pa_csv.WriteOptions(include_header=True)) as writer:
        yield from sink.pieces()
        for block in plan.blocks():
            batch = pa.record_batch(block, schema=schema)  # zero-copy: the block's arrays
            for start in range(0, batch.num_rows, CSV_ROWS):
                writer.write_batch(batch.slice(start, CSV_ROWS))
                yield from sink.pieces()
    yield from sink.pieces()


class _Sink:
    """A write-only file that hands out what was written since the last `pieces()` (for CSV and Parquet)."""

    def __init__(self) -> None:
        self._parts: list[bytes] = []
        self._position = 0
        self.closed = False

    def write(self, data) -> int:
        data = bytes(data)
        self._parts.append(data)
        self._position += len(data)
        return len(data)

    def tell(self) -> int:
        return self._position

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self.closed = True

    def pieces(self) -> Iterator[bytes]:
        """What was written since the last call, in pieces of about STREAM_BYTES (a part that large passes
        uncopied); each part is let go as its piece leaves, so a row group is held once, not twice."""
        parts, self._parts = self._parts[::-1], []
        piece, size = [], 0
        while parts:
            piece.append(parts.pop())
            size += len(piece[-1])
            if size >= STREAM_BYTES or not parts:
                yield b"".join(piece)
                piece, size = [], 0


def _parquet_chunks(plan: _Plan) -> Iterator[bytes]:
    import pyarrow.parquet as pq

    schema = pa.schema([pa.field(c.name, pa.float64(), metadata={"unit": c.unit, "source": c.source})
                        for c in plan.columns],
                       metadata={"hmcl": json.dumps(plan.metadata), "units": json.dumps(plan.units),
                                 "events": json.dumps(plan.events), "parameters": json.dumps(plan.parameters)})
    sink = _Sink()
    writer = pq.ParquetWriter(sink, schema, compression="zstd", use_dictionary=False)
    for block in plan.blocks(ROW_GROUP_ROWS):
        writer.write_table(pa.table(block, schema=schema))  # zero-copy: the block's arrays
        yield from sink.pieces()
    writer.close()
    yield from sink.pieces()


def _mat_tag(data_type: int, n_bytes: int) -> bytes:
    return struct.pack("<II", data_type, n_bytes)


def _pad8(n: int) -> int:
    return -n % 8


_MI_INT8, _MI_INT32, _MI_UINT32, _MI_DOUBLE, _MI_MATRIX = 1, 5, 6, 9, 14
_MX_DOUBLE_CLASS = 6


def _mat_vector_header(name: str, rows: int) -> bytes:
    """The MAT v5 element header of a real double column vector [rows x 1] named `name`; its 8 * rows bytes
    of little-endian float64 follow (a multiple of 8: no padding)."""
    encoded = name.encode("ascii")
    data_bytes = 8 * rows
    body = (_mat_tag(_MI_UINT32, 8) + struct.pack("<II", _MX_DOUBLE_CLASS, 0)
            + _mat_tag(_MI_INT32, 8) + struct.pack("<ii", rows, 1)
            + _mat_tag(_MI_INT8, len(encoded)) + encoded + b"\0" * _pad8(len(encoded))
            + _mat_tag(_MI_DOUBLE, data_bytes))
    return _mat_tag(_MI_MATRIX, len(body) + data_bytes) + body


def _table_struct(rows: list[dict]) -> dict:
    """Event rows as a MATLAB struct of columns: t_s and id as double vectors, the rest cell arrays of text."""
    out = {}
    for column in EVENT_COLUMNS:
        values = [r[column] for r in rows]
        if column in ("id", "t_s"):
            out[column] = np.array([np.nan if v is None else float(v) for v in values], dtype=np.float64).reshape(-1, 1)
        else:
            cell = np.empty((len(values), 1), dtype=object)
            for i, v in enumerate(values):
                cell[i, 0] = v
            out[column] = cell
    return out


def _mat_chunks(plan: _Plan) -> Iterator[bytes]:
    from scipy.io import savemat

    rows = plan.row_count()
    small = io.BytesIO()
    savemat(small, {"hmcl": {"metadata_json": json.dumps(plan.metadata)}, "units": plan.units,
                    "events": _table_struct(plan.events), "parameters": _table_struct(plan.parameters)},
            long_field_names=True)
    with tempfile.TemporaryFile(prefix="hmcl-export-", suffix=".mat") as file:
        file.write(small.getvalue())
        offsets = []
        for column in plan.columns:  # each vector's header, then room for its rows (known: one pass fills all)
            file.write(_mat_vector_header(column.name, rows))
            offsets.append(file.tell())
            file.seek(8 * rows, io.SEEK_CUR)
        file.truncate(file.tell())
        written = 0
        for block in plan.blocks():
            if written + len(block[0]) > rows:
                raise RuntimeError(f"recording changed while exporting: more than the {rows} rows counted")
            for offset, values in zip(offsets, block):
                file.seek(offset + 8 * written)
                file.write(np.ascontiguousarray(values, dtype="<f8"))
            written += len(block[0])
        yield from _stream(file)


def _h5_chunks(plan: _Plan) -> Iterator[bytes]:
    import h5py

    rows = plan.row_count()
    with tempfile.TemporaryFile(prefix="hmcl-export-", suffix=".h5") as file:
        # Blocks fill whole chunks, so no chunk cache is needed (HDF5 2.0's default one held ~300 MB at 40 signals).
        with h5py.File(file, "w", rdcc_nbytes=0) as h5:
            h5.attrs["metadata"] = json.dumps(plan.metadata)
            h5.attrs["units"] = json.dumps(plan.units)
            group = h5.create_group("signals")
            chunk_rows = max(1, min(BLOCK_ROWS, rows))
            datasets = []
            for column in plan.columns:
                dataset = group.create_dataset(column.name, shape=(rows,), maxshape=(None,), dtype="f8",
                                               chunks=(chunk_rows,))
                dataset.attrs["unit"] = column.unit
                dataset.attrs["source"] = column.source
                datasets.append(dataset)
            start = 0
            for block in plan.blocks():
                if start + len(block[0]) > rows:
                    raise RuntimeError(f"recording changed while exporting: more than the {rows} rows counted")
                for dataset, values in zip(datasets, block):
                    dataset[start:start + len(values)] = values
                start += len(block[0])
            for table, event_rows in (("events", plan.events), ("parameters", plan.parameters)):
                _h5_table(h5.create_group(table), event_rows)
        yield from _stream(file)


def _stream(file) -> Iterator[bytes]:
    """A file built on disk, from its start, in pieces of STREAM_BYTES."""
    file.seek(0)
    while piece := file.read(STREAM_BYTES):
        yield piece


def _h5_table(group, rows: list[dict]) -> None:
    import h5py

    text = h5py.string_dtype()
    for column in EVENT_COLUMNS:
        values = [r[column] for r in rows]
        if column in ("id", "t_s"):
            group.create_dataset(column, data=np.array([np.nan if v is None else float(v) for v in values]))
        else:
            group.create_dataset(column, data=np.array(values, dtype=object), dtype=text)
