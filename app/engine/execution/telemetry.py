"""Fixed-size ring buffer of every engine signal at 2 kHz: one writer that never waits, many readers.

The signal set is data: an ordered tuple of (name, unit) pairs given at construction, one float64
column each, names carrying their unit (`t_s`, `p_lv_Pa`). Memory is one block allocated up front:

    header  int64[8]                    magic, layout version, capacity, signal count, schema length,
                                        write count (rows ever written), two holds (below)
    schema  UTF-8 JSON, padded to 64 B  {"signals": [[name, unit], ...], "start": the run's start document
                                        (app/engine/execution/documents.py) or null}, so another process can attach
                                        by name and a reader knows the run (its design, protocol) without asking
    data    float64[capacity, signals]  row k lives in slot k % capacity

Writer (`write`, or the compiled `ring_write` from inside a numba kernel): release fence, store the
row into its slot, release fence, publish count = k + 1. No lock, no allocation, no system call.
While row k is being stored, the slot it overwrites holds row k − capacity.

Reader (seqlock style, `read_since`, `latest`): load the count c1, acquire fence, copy the rows it
wants, acquire fence, load the count again as c2. Any row k < c2 + 1 − capacity may have been
overwritten during the copy (row c2 may be half written into its slot), so it is dropped and
reported as missed, so one read returns at most capacity − 1 rows. A reader never retries, never
waits and never stalls the writer.

Holds, for the readers that must see every row (the recording, the run's metrics): such a reader
publishes in a hold slot the sequence number it reads next (`hold`, −1 = no hold). A writer that is free to
wait — an unpaced run, which would otherwise lap its recorder by computing faster than disk and metrics
take rows — calls `wait_for_room(n)` before appending n rows, and waits while they would overwrite a row a
hold still needs. A paced writer never waits: a reader that falls behind a real-time run counts the rows
it missed.

The backing store is private memory or, with `shared=True`, a `multiprocessing.shared_memory` block
that another process opens with `TelemetryBuffer.attach(name)` (same API), so the engine can move
into its own process. The fences are compiled into the numba kernels; on x86-64 they cost nothing
but stop the compiler from reordering the stores.
"""

import json
import mmap
import os
import sys
import time
from collections.abc import Sequence
from multiprocessing.shared_memory import SharedMemory

import numpy as np
from numba import njit, types
from numba.extending import intrinsic

_MAGIC = int.from_bytes(b"HMCLTEL1", "little")
"""Header word 0 of a telemetry block."""
_LAYOUT_VERSION = 2
"""2: the schema block holds the start document beside the signals (1: the signals alone)."""
_H_MAGIC, _H_VERSION, _H_CAPACITY, _H_SIGNALS, _H_SCHEMA_BYTES, _H_COUNT, _H_HOLD0 = range(7)
HOLD_RECORDING, HOLD_METRICS = 0, 1
"""Hold slots (module docstring): the recorder's and the run's metrics follower's."""
_N_HOLDS = 2
HOLD_WAIT_S = 10.0
"""Longest a writer waits for a hold to move before it writes anyway (a reader that died must not stall a run;
the reader, if alive, counts what it missed)."""
_HEADER_WORDS = 8
_ALIGN = 64


@intrinsic
def _release_fence(typingctx):
    """LLVM `fence release`: earlier loads and stores complete before later stores."""

    def codegen(context, builder, signature, args):
        builder.fence("release")
        return context.get_dummy_value()

    return types.void(), codegen


@intrinsic
def _acquire_fence(typingctx):
    """LLVM `fence acquire`: earlier loads complete before later loads and stores."""

    def codegen(context, builder, signature, args):
        builder.fence("acquire")
        return context.get_dummy_value()

    return types.void(), codegen


@njit(cache=True)
def ring_write(data, header, row):
    """Append one row (float64[signals]) to the ring `data` and publish it in `header`.

    Callable from Python (`TelemetryBuffer.write`) or from another numba kernel with
    `buffer.data` and `buffer.header`. Raises ValueError if the row has the wrong length.
    """
    n = data.shape[1]
    if row.shape[0] != n:
        raise ValueError("telemetry row length differs from the schema")
    seq = header[_H_COUNT]
    slot = seq % data.shape[0]
    _release_fence()
    for j in range(n):
        data[slot, j] = row[j]
    _release_fence()
    header[_H_COUNT] = seq + 1


@njit(cache=True)
def ring_write_block(data, header, rows):
    """Append rows (float64[n, signals]) in order, each published as `ring_write` publishes one."""
    for i in range(rows.shape[0]):
        ring_write(data, header, rows[i])


@njit(cache=True)
def _ring_copy(data, header, start, out):
    """Copy rows start .. start + len(out) − 1 into out; return the first row not overwritten meanwhile."""
    _acquire_fence()
    capacity = data.shape[0]
    for i in range(out.shape[0]):
        slot = (start + i) % capacity
        for j in range(data.shape[1]):
            out[i, j] = data[slot, j]
    _acquire_fence()
    return max(start, header[_H_COUNT] + 1 - capacity)


def _validate_signals(signals) -> tuple:
    """The schema as a tuple of (name, unit) string pairs; raise ValueError if names repeat or are empty."""
    schema = tuple((str(name), str(unit)) for name, unit in signals)
    names = [name for name, _ in schema]
    if not schema or any(not name.isidentifier() for name in names):
        raise ValueError(f"telemetry signal names must be non-empty identifiers, got {names}")
    if len(set(names)) != len(names):
        raise ValueError(f"telemetry signal names repeat: {names}")
    return schema


def _padded(n_bytes: int) -> int:
    """n_bytes rounded up to the 64-byte alignment."""
    return -(-n_bytes // _ALIGN) * _ALIGN


def _attach_untracked(name: str):
    """(buffer, close) of an existing block, opened so that this process's exit does not unlink it."""
    if sys.version_info >= (3, 13):
        shm = SharedMemory(name=name, track=False)
        return shm.buf, shm.close
    if os.name == "nt":
        shm = SharedMemory(name=name)
        return shm.buf, shm.close
    # Python < 3.13 registers every attach with the resource tracker, which unlinks the creator's
    # block when this process ends (cpython gh-82300): open it as 3.13's track=False does.
    import _posixshmem

    fd = _posixshmem.shm_open("/" + name, os.O_RDWR, mode=0o600)
    try:
        mapping = mmap.mmap(fd, os.fstat(fd).st_size)
    finally:
        os.close(fd)
    return mapping, mapping.close


class TelemetryBuffer:
    """Ring buffer of `capacity` rows of the given signals (see the module docstring)."""

    def __init__(self, signals: Sequence[tuple[str, str]], capacity: int, *, shared: bool = False,
                 name: str | None = None, start: dict | None = None) -> None:
        """Allocate the block: private memory, or a new shared-memory block (named `name` if given); start: the
        run's start document as JSON (documents.Start.to_json), kept in the header."""
        self.signals = _validate_signals(signals)
        self.start = start
        """The run's start document (JSON form), None if the writer gave none."""
        if capacity < 2:
            raise ValueError(f"telemetry capacity {capacity} rows is below the minimum of 2")
        schema_json = json.dumps({"signals": [list(s) for s in self.signals], "start": start}).encode()
        header_bytes = _HEADER_WORDS * 8
        schema_bytes = _padded(len(schema_json))
        total = header_bytes + schema_bytes + capacity * len(self.signals) * 8
        self._shm = SharedMemory(name=name, create=True, size=total) if shared else None
        self._name = self._shm.name if shared else None
        memory = self._shm.buf if shared else bytearray(total)
        self._release = self._shm.close if shared else None
        self._map(memory, capacity, len(self.signals), schema_bytes)
        self.header[:] = 0
        self.header[_H_MAGIC] = _MAGIC
        self.header[_H_VERSION] = _LAYOUT_VERSION
        self.header[_H_CAPACITY] = capacity
        self.header[_H_SIGNALS] = len(self.signals)
        self.header[_H_SCHEMA_BYTES] = len(schema_json)
        self.header[_H_HOLD0:_H_HOLD0 + _N_HOLDS] = -1
        np.frombuffer(memory, np.uint8, len(schema_json), header_bytes)[:] = np.frombuffer(schema_json, np.uint8)

    @classmethod
    def attach(cls, name: str) -> "TelemetryBuffer":
        """Open the shared block another process created as TelemetryBuffer(..., shared=True)."""
        memory, release = _attach_untracked(name)
        header = np.frombuffer(memory, np.int64, _HEADER_WORDS, 0)
        if header[_H_MAGIC] != _MAGIC or header[_H_VERSION] != _LAYOUT_VERSION:
            del header
            release()
            raise ValueError(f"shared memory block {name!r} is not a telemetry buffer of layout {_LAYOUT_VERSION}")
        capacity, n_signals, n_schema = (int(header[i]) for i in (_H_CAPACITY, _H_SIGNALS, _H_SCHEMA_BYTES))
        del header
        self = cls.__new__(cls)
        self._shm, self._name, self._release = None, name, release
        schema = json.loads(bytes(memory[_HEADER_WORDS * 8:_HEADER_WORDS * 8 + n_schema]))
        self.signals, self.start = _validate_signals(schema["signals"]), schema["start"]
        self._map(memory, capacity, n_signals, _padded(n_schema))
        return self

    def _map(self, memory, capacity: int, n_signals: int, schema_bytes: int) -> None:
        """Create the header and data views on the block."""
        self.header = np.frombuffer(memory, np.int64, _HEADER_WORDS, 0)
        offset = _HEADER_WORDS * 8 + schema_bytes
        self.data = np.frombuffer(memory, np.float64, capacity * n_signals, offset).reshape(capacity, n_signals)
        self.capacity = capacity
        self.names = tuple(name for name, _ in self.signals)
        self.units = tuple(unit for _, unit in self.signals)

    @property
    def name(self) -> str | None:
        """Name of the shared-memory block (pass it to `attach`), None for private memory."""
        return self._name

    @property
    def count(self) -> int:
        """Rows written since construction; the next row gets this sequence number."""
        return int(self.header[_H_COUNT])

    def column(self, name: str) -> int:
        """Column index of a signal; KeyError naming the known signals if absent."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no telemetry signal {name!r}; signals: {', '.join(self.names)}") from None

    def warm_up(self) -> None:
        """Load `ring_write` now (from numba's cache, or compiled on a cold one) on a scratch ring of this ring's
        types, so that a live link's first row does not wait for it: that first call held the UDP engine's first
        period for tens of milliseconds (issue 15)."""
        ring_write(np.zeros((1, self.data.shape[1]), self.data.dtype), np.zeros_like(self.header),
                   np.zeros(self.data.shape[1]))

    def write(self, row: np.ndarray) -> None:
        """Append one row (float64 array in schema order). The single writer only."""
        ring_write(self.data, self.header, row)

    def write_block(self, rows: np.ndarray) -> None:
        """Append rows (float64[n, signals] in schema order), oldest first. The single writer only."""
        ring_write_block(self.data, self.header, rows)

    def hold(self, slot: int, seq: int) -> None:
        """Publish in hold `slot` (HOLD_*) that its reader reads row seq next (−1: it holds nothing)."""
        self.header[_H_HOLD0 + slot] = seq

    def room(self) -> int:
        """Rows the writer can append now without overwriting one that a hold still needs (a reader treats the
        slot of the row after the newest as being written, so a hold keeps capacity − 1 rows readable)."""
        count = int(self.header[_H_COUNT])
        holds = [int(h) for h in self.header[_H_HOLD0:_H_HOLD0 + _N_HOLDS] if h >= 0]
        return self.capacity - 1 - (count - min(holds)) if holds else self.capacity

    def wait_for_room(self, n: int, poll_s: float = 1e-3, timeout_s: float = HOLD_WAIT_S) -> bool:
        """Wait until n rows fit without overwriting a held row (at most timeout_s); returns whether they do."""
        deadline = time.monotonic() + timeout_s
        while self.room() < n:
            if time.monotonic() >= deadline:
                return False
            time.sleep(poll_s)
        return True

    def read_since(self, seq: int, max_rows: int | None = None) -> tuple[np.ndarray, int, int]:
        """Rows with sequence numbers from seq on (at most max_rows), as (rows, next_seq, missed).

        rows is a new float64 array [n, signals]; next_seq the sequence number to ask for next;
        missed the rows from seq on that were overwritten before they could be read, so that
        len(rows) + missed == next_seq − seq.
        """
        count = self.count
        if not 0 <= seq <= count:
            raise ValueError(f"telemetry sequence {seq} is outside 0-{count} (rows written so far)")
        start = max(seq, count - self.capacity)
        end = count if max_rows is None else min(count, start + max_rows)
        out = np.empty((end - start, len(self.signals)))
        first_valid = min(int(_ring_copy(self.data, self.header, start, out)), end)
        rows = out[first_valid - start:]
        return rows, end, end - seq - len(rows)

    def latest(self, n: int) -> np.ndarray:
        """The newest min(n, available) rows, oldest first (fewer if the writer laps the copy)."""
        return self.read_since(max(0, self.count - n))[0]

    def close(self) -> None:
        """Drop the views; the creator of a shared block also unlinks it."""
        self.header = self.data = None
        if self._release is not None:
            try:
                self._release()
            except BufferError:  # a reader thread still holds a view: the mapping goes when it lets go
                pass
            self._release = None
        if self._shm is not None:
            self._shm.unlink()
            self._shm = None

    def __enter__(self) -> "TelemetryBuffer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def decimate(rows: np.ndarray, max_points: int, time_column: int = 0) -> np.ndarray:
    """Min/max envelope of rows for a live plot, at most max_points rows (max_points >= 2).

    Rows are split into max_points // 2 consecutive buckets; each gives two rows: the bucket's first
    and last time in `time_column`, and each other column's minimum then maximum (NaN propagates,
    so a bad sample stays visible). Fewer than max_points rows come back unchanged.
    """
    if max_points < 2:
        raise ValueError(f"decimate needs max_points >= 2, got {max_points}")
    n = rows.shape[0]
    if n <= max_points:
        return rows
    buckets = max_points // 2
    starts = (np.arange(buckets) * n) // buckets
    ends = np.append(starts[1:], n) - 1
    out = np.empty((2 * buckets, rows.shape[1]))
    out[0::2] = np.minimum.reduceat(rows, starts, axis=0)
    out[1::2] = np.maximum.reduceat(rows, starts, axis=0)
    out[0::2, time_column] = rows[starts, time_column]
    out[1::2, time_column] = rows[ends, time_column]
    return out
