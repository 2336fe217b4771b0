"""The last seconds of selected telemetry columns, reduced for display as the rows arrive.

The 2 kHz rows are grouped into buckets of `bucket_rows` consecutive rows; each complete bucket gives
two envelope rows, per column its minimum and maximum in the order they occurred (so a falling edge
does not zigzag, as telemetry's `decimate`, minimum always first, would draw it; NaN propagates), at
the bucket's first and last time. It also gives every sample_rows-th row as a sample, for x-y plots
such as the pressure-volume loop, where an envelope would break the pairing of x and y. A partial
bucket waits for the next feed. Both windows keep the rows newer than `seconds` before their newest.
"""

import numpy as np


class LiveWindow:
    """Rolling display window of `columns` (names) of a telemetry buffer with signal names `names`."""

    def __init__(self, names: tuple, columns: tuple, seconds: float, bucket_rows: int, sample_rows: int) -> None:
        """Columns absent from `names` read as NaN (`present` tells which exist). The first column is time, s."""
        if sample_rows < 1 or bucket_rows % sample_rows:
            raise ValueError(f"bucket_rows {bucket_rows} is not a multiple of sample_rows {sample_rows} >= 1")
        self.columns = tuple(columns)
        self.present = frozenset(c for c in self.columns if c in names)
        self._index = np.array([names.index(c) if c in names else -1 for c in self.columns])
        self._missing = self._index < 0
        self.seconds = float(seconds)
        self.bucket_rows, self.sample_rows = bucket_rows, sample_rows
        self._pending = np.empty((0, len(self.columns)))
        self.envelope = np.empty((0, len(self.columns)))
        """Min/max rows of the window, oldest first ([2 × buckets, columns])."""
        self.samples = np.empty((0, len(self.columns)))
        """Every sample_rows-th row, oldest first."""
        self.latest: np.ndarray | None = None
        """The newest raw row (selected columns), None before the first."""

    def col(self, name: str) -> int:
        """Position of a column in the window's rows."""
        return self.columns.index(name)

    def feed(self, rows: np.ndarray) -> None:
        """Take new telemetry rows (all buffer columns, oldest first)."""
        if len(rows) == 0:
            return
        selected = rows[:, np.where(self._missing, 0, self._index)]
        selected[:, self._missing] = np.nan
        self.latest = selected[-1].copy()
        pending = np.concatenate((self._pending, selected))
        complete = len(pending) // self.bucket_rows * self.bucket_rows
        self._pending = pending[complete:]
        if complete == 0:
            return
        full = pending[:complete]
        buckets = complete // self.bucket_rows
        self.envelope = self._trim(np.concatenate((self.envelope, _ordered_envelope(full, buckets))))
        self.samples = self._trim(np.concatenate((self.samples, full[::self.sample_rows])))

    def _trim(self, rows: np.ndarray) -> np.ndarray:
        return rows[rows[:, 0] >= rows[-1, 0] - self.seconds]


def _ordered_envelope(rows: np.ndarray, buckets: int) -> np.ndarray:
    """[2 × buckets, columns]: each bucket's extremes in time order; column 0 its first and last time."""
    groups = rows.reshape(buckets, -1, rows.shape[1])
    low, high = groups.min(axis=1), groups.max(axis=1)
    max_first = groups.argmax(axis=1) < groups.argmin(axis=1)
    out = np.empty((2 * buckets, rows.shape[1]))
    out[0::2] = np.where(max_first, high, low)
    out[1::2] = np.where(max_first, low, high)
    out[0::2, 0] = groups[:, 0, 0]
    out[1::2, 0] = groups[:, -1, 0]
    return out
