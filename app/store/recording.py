"""Crash-safe recording of the telemetry ring buffer: a recorder thread, and a reader for exports.

Format: a directory of Arrow IPC *stream* files, `segment-000000.arrows`, `segment-000001.arrows`, ...
Each starts with the schema (one float64 or float32 column per signal, the unit in the field
metadata `unit`; the schema metadata holds the format name, sample period, time column and the
caller's metadata as JSON) followed by one record batch per flush, every `flush_interval_s`
(0.25 s, 500 rows at 2 kHz). A segment is closed, with the stream's end marker, after
`segment_s` of data (1 h) and the next one begins.

Why this and not HDF5 in SWMR mode or Parquet:
- SIGKILL: a stream file is append-only. Each flush hands whole batches to the kernel (and fsyncs),
  so a killed process leaves every flushed batch intact and at most a truncated last message, which
  the reader detects and skips. An HDF5 file killed while open for writing keeps its consistency
  flags set and will not reopen without `h5clear` (h5py#1807); its metadata cache is rewritten in
  place, so a crash mid-flush can damage the file rather than its tail. A Parquet file's footer is
  written at close: a killed writer leaves an unreadable file, unless each second gets its own file.
- A week: 40 signals at 2 kHz measured 38.5 MB/min as raw float64, 28.9 MB/min with zstd and
  13.5 MB/min with zstd and float32 for all but time (waveforms with noise, smooth internals and
  step-wise set-points): 290 or 136 GB in 168 one-hour segment files a week, each of bounded size,
  so one damaged file never costs the run and finished segments can be moved while it goes on.
- Streaming export: batches are read one at a time from a memory map (only the requested columns
  are decompressed), a time window skips whole segments by their first time stamp, so a CSV,
  Parquet, MAT or HDF5 export of any window and decimation never holds the run in memory.
- Readers while writing: a stream has no footer, so a reader sees every flushed batch of a file
  still being written; a half-written last batch is the same case as a crash.
pyarrow is also what the later Parquet export and the analysis DataFrames need.
"""

import json
import os
import threading
from collections.abc import Collection, Iterator
from pathlib import Path

import numpy as np
import pyarrow as pa

from app.engine.execution.telemetry import TelemetryBuffer
from app.store import PRIVATE_FILE_MODE

FORMAT = "hmcl-recording/1"
"""Value of the schema metadata key `format`."""

CHASE_ROWS = 256
"""Rows waiting after a batch that make the recorder write another at once rather than at the next flush."""

_SEGMENT = "segment-{:06d}.arrows"
_SEGMENT_GLOB = "segment-*.arrows"


class Recorder(threading.Thread):
    """Thread that appends the buffer's rows to a recording directory until `stop()`."""

    def __init__(self, buffer: TelemetryBuffer, directory: str | os.PathLike, *, sample_period_s: float,
                 time_signal: str = "t_s", flush_interval_s: float = 0.25, segment_s: float = 3600.0,
                 compression: str | None = "zstd", float32_signals: Collection[str] = (), fsync: bool = True,
                 metadata: dict | None = None, start_seq: int | None = None, hold: int | None = None) -> None:
        """Record `buffer` from start_seq (default: its current count) into `directory` (new or empty).

        hold: a hold slot of the buffer (telemetry.HOLD_RECORDING) in which the recorder publishes what it has
        read, from start_seq on, so that an unpaced writer waits for it instead of overwriting rows not yet on
        disk; released when the recorder ends.

        float32_signals are stored in single precision (never the time signal); metadata (JSON
        values, for example the run id) goes into every segment's schema.
        """
        super().__init__(name="hmcl-recorder", daemon=True)
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        if any(self.directory.glob(_SEGMENT_GLOB)):
            raise FileExistsError(f"{self.directory} already holds a recording")
        buffer.column(time_signal)
        unknown = set(float32_signals) - set(buffer.names)
        if unknown or time_signal in float32_signals:
            raise ValueError(f"float32_signals must be signals other than {time_signal}: {sorted(unknown)}")
        self._buffer = buffer
        self._flush_interval_s = flush_interval_s
        self._segment_rows = max(1, round(segment_s / sample_period_s))
        self._batch_rows = max(1, round(1.0 / sample_period_s))  # <= 1 s per batch when catching up
        self._options = pa.ipc.IpcWriteOptions(compression=compression)
        self._dtypes = [np.float32 if name in float32_signals else np.float64 for name in buffer.names]
        schema_metadata = {"format": FORMAT, "sample_period_s": repr(float(sample_period_s)),
                           "time_signal": time_signal, "metadata": json.dumps(metadata or {})}
        self._schema = pa.schema(
            [pa.field(name, pa.from_numpy_dtype(dtype), metadata={"unit": unit})
             for (name, unit), dtype in zip(buffer.signals, self._dtypes)], metadata=schema_metadata)
        self._fsync = fsync
        self._seq = buffer.count if start_seq is None else start_seq
        self._hold = hold
        if hold is not None:
            buffer.hold(hold, self._seq)
        self._stop_requested = threading.Event()
        self._segment_index = 0
        self._rows_in_segment = 0
        self._raw = self._stream = self._writer = None
        self.rows_written = 0
        """Rows on disk so far."""
        self.rows_missed = 0
        """Rows the ring buffer overwrote before the recorder read them (a gap in the time column)."""
        self.error: BaseException | None = None
        """What ended the thread early (for example a full disk), else None."""
        self._open_segment()

    def _open_segment(self) -> None:
        """Start the next segment file with its schema, flushed so that even an empty one is valid."""
        path = self.directory / _SEGMENT.format(self._segment_index)
        os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, PRIVATE_FILE_MODE))  # private, then Arrow's
        raw = pa.OSFile(str(path), "wb")
        self._stream = pa.BufferedOutputStream(raw, 1 << 20)
        self._raw = raw
        self._writer = pa.ipc.new_stream(self._stream, self._schema, options=self._options)
        # Arrow writes the stream's schema with its first batch: an empty one puts it on disk now, so a run that
        # ends before its first rows (a crash while the engine starts) still leaves a recording that opens.
        self._writer.write_batch(pa.RecordBatch.from_pylist([], schema=self._schema))
        self._rows_in_segment = 0
        self._flush()

    def _close_segment(self) -> None:
        """Write the end-of-stream marker and close the file."""
        self._writer.close()
        self._flush()
        self._stream.close()
        self._segment_index += 1

    def _flush(self) -> None:
        self._stream.flush()
        if self._fsync:
            os.fsync(self._raw.fileno())

    def _drain(self, chase_rows: int = CHASE_ROWS) -> None:
        """Append the rows the buffer holds beyond the last one recorded, then flush.

        After the first batch it goes on only while at least chase_rows more are waiting (a writer far
        faster than real time); fewer wait for the next flush. Chasing every new row would cut them
        into batches of a few rows, each with its own per-column headers (1 kB a row when paced)."""
        wrote = False
        waiting = 1
        while self._buffer.count - self._seq >= waiting:
            room = self._segment_rows - self._rows_in_segment
            rows, self._seq, missed = self._buffer.read_since(self._seq, max_rows=min(room, self._batch_rows))
            if self._hold is not None:
                self._buffer.hold(self._hold, self._seq)
            waiting = chase_rows
            self.rows_missed += missed
            if len(rows):
                columns = np.ascontiguousarray(rows.T)
                arrays = [pa.array(column.astype(dtype, copy=False))
                          for column, dtype in zip(columns, self._dtypes)]
                self._writer.write_batch(pa.record_batch(arrays, schema=self._schema))
                self.rows_written += len(rows)
                self._rows_in_segment += len(rows)
                wrote = True
            if self._rows_in_segment >= self._segment_rows:
                self._close_segment()
                self._open_segment()
                wrote = False
        if wrote:
            self._flush()

    def run(self) -> None:
        try:
            while not self._stop_requested.wait(self._flush_interval_s):
                self._drain()
            self._drain(chase_rows=1)  # everything, at the end
            self._close_segment()
        except BaseException as error:  # kept for the engine to report; the thread must not die silently
            self.error = error
        finally:
            if self._hold is not None:
                self._buffer.hold(self._hold, -1)

    def stop(self, timeout: float | None = 10.0) -> None:
        """Record what is left in the buffer, close the recording and wait for the thread."""
        self._stop_requested.set()
        self.join(timeout)
        if self.error is not None:
            raise RuntimeError(f"recorder of {self.directory} failed") from self.error


class Recording:
    """A recording directory opened for reading, complete, still being written, or cut by a crash."""

    def __init__(self, directory: str | os.PathLike) -> None:
        self.directory = Path(directory)
        segments = sorted(self.directory.glob(_SEGMENT_GLOB))
        schema = None
        for path in segments:
            try:
                schema = pa.ipc.open_stream(pa.OSFile(str(path))).schema
                break
            except (OSError, pa.ArrowInvalid):
                continue
        if schema is None or schema.metadata is None or schema.metadata.get(b"format") != FORMAT.encode():
            raise FileNotFoundError(f"no {FORMAT} recording in {self.directory}")
        self.signals = tuple((field.name, field.metadata[b"unit"].decode()) for field in schema)
        """(name, unit) of every column, in order."""
        self.sample_period_s = float(schema.metadata[b"sample_period_s"])
        self.time_signal = schema.metadata[b"time_signal"].decode()
        self.metadata = json.loads(schema.metadata[b"metadata"])
        """The metadata the recorder was given."""
        self._names = [name for name, _ in self.signals]
        self._time_index = self._names.index(self.time_signal)
        self._segment_starts: dict[Path, float | None] = {}

    def _segments(self) -> list[Path]:
        return sorted(self.directory.glob(_SEGMENT_GLOB))

    def _batches(self, path: Path, columns: list[int]) -> Iterator[pa.RecordBatch]:
        """The segment's intact batches with the given columns; stops at a truncated or damaged tail."""
        try:
            reader = pa.ipc.open_stream(pa.OSFile(str(path)),
                                        options=pa.ipc.IpcReadOptions(included_fields=columns))
            while True:
                yield reader.read_next_batch()
        except StopIteration:
            return
        except (OSError, pa.ArrowInvalid):
            return

    def _segment_start(self, path: Path, last: bool) -> float | None:
        """Time of a segment's first row (None if it has none); cached unless it is still growing."""
        if path in self._segment_starts:
            return self._segment_starts[path]
        start = None
        for batch in self._batches(path, [self._time_index]):
            if batch.num_rows:
                start = float(batch.column(0)[0].as_py())
                break
        if not last or start is not None:
            self._segment_starts[path] = start
        return start

    @property
    def complete(self) -> bool:
        """True when the recorder closed the recording (its last segment ends with the end marker)."""
        segments = self._segments()
        if not segments:
            return False
        with open(segments[-1], "rb") as file:
            file.seek(max(0, segments[-1].stat().st_size - 8))
            return file.read() == b"\xff\xff\xff\xff\x00\x00\x00\x00"

    @property
    def t_first_s(self) -> float | None:
        """Time of the first recorded row, s (None before any)."""
        segments = self._segments()
        for i, path in enumerate(segments):
            start = self._segment_start(path, i == len(segments) - 1)
            if start is not None:
                return start
        return None

    @property
    def t_last_s(self) -> float | None:
        """Time of the last intact row on disk, s (None before any)."""
        for path in reversed(self._segments()):
            last = None
            for batch in self._batches(path, [self._time_index]):
                if batch.num_rows:
                    last = batch.column(0)[batch.num_rows - 1].as_py()
            if last is not None:
                return float(last)
        return None

    @property
    def duration_s(self) -> float:
        """Recorded time span including the last sample's period, s (0 when empty)."""
        first, last = self.t_first_s, self.t_last_s
        return 0.0 if first is None else last - first + self.sample_period_s

    def iter_columns(self, signals: Collection[str] | None = None, t0: float | None = None,
                     t1: float | None = None, every: int = 1) -> Iterator[list[np.ndarray]]:
        """Yield the rows with t0 <= t < t1, every `every`-th one, as one float64 array per signal.

        signals defaults to all, in recording order; the decimation counts rows from the first one in
        the window across chunk boundaries. Only one batch is in memory at a time; the arrays are
        views of it where no conversion is needed (read-only). The time signal increases row by row
        (the recorder writes rows in sequence), so a window is a slice of each batch.
        """
        names = list(self._names if signals is None else signals)
        missing = [name for name in names if name not in self._names]
        if missing or every < 1:
            raise ValueError(f"unknown signals {missing} (recorded: {', '.join(self._names)}) "
                             f"or every={every} < 1")
        columns = sorted({self._names.index(name) for name in names} | {self._time_index})
        position = {index: k for k, index in enumerate(columns)}
        picks = [position[self._names.index(name)] for name in names]
        time_pick = position[self._time_index]
        segments = self._segments()
        starts = [self._segment_start(path, i == len(segments) - 1) for i, path in enumerate(segments)]
        phase = 0
        for i, path in enumerate(segments):
            following = [s for s in starts[i + 1:] if s is not None]
            if t0 is not None and following and following[0] <= t0:
                continue
            if t1 is not None and starts[i] is not None and starts[i] >= t1:
                break
            for batch in self._batches(path, columns):
                t = batch.column(time_pick).to_numpy()
                low = 0 if t0 is None else int(np.searchsorted(t, t0, "left"))
                high = len(t) if t1 is None else int(np.searchsorted(t, t1, "left"))
                first = low + (-phase) % every
                phase = (phase + max(0, high - low)) % every
                if first < high:
                    yield [batch.column(k).to_numpy()[first:high:every].astype(np.float64, copy=False)
                           for k in picks]
                if high < len(t):
                    return

    def iter_chunks(self, signals: Collection[str] | None = None, t0: float | None = None,
                    t1: float | None = None, every: int = 1) -> Iterator[np.ndarray]:
        """Yield float64 arrays [rows, len(signals)] of the rows with t0 <= t < t1, every `every`-th one
        (iter_columns, as rows)."""
        for columns in self.iter_columns(signals, t0, t1, every):
            yield np.column_stack(columns)


def open_recording(directory: str | os.PathLike) -> Recording:
    """Open a recording directory for reading (FileNotFoundError if it holds none)."""
    return Recording(directory)
