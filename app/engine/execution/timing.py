"""Timing health of the fixed-step engine loop, as ros2_control reports it (notes/dashboards.md §5).

Per step the loop records its execution time and its lateness (how far past its deadline it started
the next step). Both go into log-spaced histograms (fixed memory, no allocation per step) from
which min, mean, p99, p99.9 and max are read; a step that starts more than one period late has
missed cycles, counted as floor(lateness / dt). An `OverrunPolicy` tolerates a number of missed
cycles per sliding window of steps and otherwise asks the engine to fault. Garbage collections that
happen during a run are counted through `gc.callbacks`.
"""

import gc
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

_BIN_EDGES_S = np.concatenate(([0.0], np.logspace(-7, 0, 701)))
"""Histogram edges, s: 0, then 100 ns to 1 s in 1 % steps (701 edges, 700 log bins + one below)."""
_FIRST_EDGE_S = float(_BIN_EDGES_S[1])
_LOG_LOW = math.log10(_FIRST_EDGE_S)
_BINS_PER_DECADE = 100.0
_LAST_BIN = len(_BIN_EDGES_S) - 2


class DurationStats:
    """Streaming min/mean/max and histogram percentiles of a duration in seconds.

    `add` runs twice in every engine period, so it is plain Python on a list (a numpy scalar update and the
    bin search as a function call made `LoopTiming.record` cost 3.0 µs of the period)."""

    __slots__ = ("counts", "n", "total_s", "min_s", "max_s")

    def __init__(self) -> None:
        self.counts = [0] * (len(_BIN_EDGES_S) - 1)
        """Samples per histogram bin (bin i: _BIN_EDGES_S[i] to [i + 1]; values above 1 s in the last)."""
        self.n = 0
        self.total_s = 0.0
        self.min_s = math.inf
        self.max_s = 0.0

    def add(self, value_s: float) -> None:
        """Record one duration (negative values count as 0)."""
        if value_s < _FIRST_EDGE_S:
            index = 0
            if value_s < 0.0:
                value_s = 0.0
        else:
            index = min(int((math.log10(value_s) - _LOG_LOW) * _BINS_PER_DECADE) + 1, _LAST_BIN)
        self.counts[index] += 1
        self.n += 1
        self.total_s += value_s
        if value_s < self.min_s:
            self.min_s = value_s
        if value_s > self.max_s:
            self.max_s = value_s

    def percentile_s(self, q: float) -> float:
        """The q-th percentile (0-100), s, read as the upper edge of its bin (1 % resolution), capped at max."""
        if self.n == 0:
            return math.nan
        rank = math.ceil(q / 100.0 * self.n)
        index = int(np.searchsorted(np.cumsum(self.counts), max(rank, 1)))
        return min(float(_BIN_EDGES_S[index + 1]), self.max_s)

    def summary_us(self) -> dict:
        """min, mean, p99, p99.9 and max in microseconds (NaN before the first sample)."""
        if self.n == 0:
            return {key: math.nan for key in ("min_us", "mean_us", "p99_us", "p99_9_us", "max_us")}
        return {
            "min_us": self.min_s * 1e6,
            "mean_us": self.total_s / self.n * 1e6,
            "p99_us": self.percentile_s(99.0) * 1e6,
            "p99_9_us": self.percentile_s(99.9) * 1e6,
            "max_us": self.max_s * 1e6,
        }


@dataclass(frozen=True)
class OverrunPolicy:
    """Tolerate at most `max_missed_cycles` missed cycles in any window of `window_steps` steps."""

    max_missed_cycles: int = 20
    """Missed cycles allowed per window (20 × 0.5 ms = 10 ms of lost control per window)."""
    window_steps: int = 2000
    """Window length in steps (2000 steps = 1 s at 2 kHz)."""


class LoopTiming:
    """Timing health of one run: execution time, lateness, missed cycles, GC pauses, overrun verdict."""

    def __init__(self, dt_s: float, policy: OverrunPolicy = OverrunPolicy()) -> None:
        self.dt_s = dt_s
        self.policy = policy
        self.execution = DurationStats()
        self.lateness = DurationStats()
        self.steps = 0
        self.missed_deadlines = 0
        """Steps that started more than one period after their deadline."""
        self.missed_cycles = 0
        """Periods lost in total: floor(lateness / dt) summed over late steps."""
        self.last_overrun_step = -1
        self.last_overrun_t_s = math.nan
        self.gc_collections = 0
        self.between_blocks = DurationStats()
        """Python's time between two paced blocks of the simulated rig (pacing.py): in no period's execution."""
        self._recent: deque = deque()
        """(step, missed cycles) of the overruns in the last `window_steps` steps: a sliding window."""
        self._recent_missed = 0
        self.overrun_fault = False
        """Set once the policy is violated; the engine faults the run on it."""

    def record(self, execution_s: float, lateness_s: float, t_s: float) -> None:
        """Record one step: its execution time and how late it started, both in s, at run time t_s."""
        self.execution.add(execution_s)
        self.lateness.add(lateness_s)
        step = self.steps
        self.steps += 1
        if lateness_s >= self.dt_s:
            cycles = int(lateness_s / self.dt_s)
            self.missed_deadlines += 1
            self.missed_cycles += cycles
            self.last_overrun_step = step
            self.last_overrun_t_s = t_s
            self._recent.append((step, cycles))  # allocates only on an overrun
            self._recent_missed += cycles
            while self._recent[0][0] <= step - self.policy.window_steps:
                self._recent_missed -= self._recent.popleft()[1]
            if self._recent_missed > self.policy.max_missed_cycles:
                self.overrun_fault = True

    def _on_gc(self, phase: str, info: dict) -> None:
        if phase == "start":
            self.gc_collections += 1

    def watch_gc(self) -> None:
        """Start counting garbage collections (call from the run's start)."""
        if self._on_gc not in gc.callbacks:
            gc.callbacks.append(self._on_gc)

    def unwatch_gc(self) -> None:
        """Stop counting garbage collections."""
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)

    def summary(self) -> dict:
        """Timing health as plain JSON-ready numbers (µs, counts, run time of the last overrun in s)."""
        return {
            "dt_us": self.dt_s * 1e6,
            "steps": self.steps,
            "execution": self.execution.summary_us(),
            "lateness": self.lateness.summary_us(),
            "missed_deadlines": self.missed_deadlines,
            "missed_cycles": self.missed_cycles,
            "missed_fraction": self.missed_deadlines / self.steps if self.steps else 0.0,
            "last_overrun_t_s": None if math.isnan(self.last_overrun_t_s) else self.last_overrun_t_s,
            "gc_collections": self.gc_collections,
            "overrun_fault": self.overrun_fault,
            **({"between_blocks": self.between_blocks.summary_us()} if self.between_blocks.n else {}),
        }
